"""vo.fileio's output checks, called by every command before its work starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from vo.errors import VOError
from vo.fileio import check_output_dir, check_output_file, check_plot_file, loads_as
from vo.trajectory import Trajectory


def test_output_file_rules(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    (tmp_path / "afile").write_text("x")
    ok = check_output_file(tmp_path / "new.txt")
    assert ok == tmp_path / "new.txt" and not ok.exists()
    for path, msg in ((tmp_path / "d", "is a folder"),
                      (tmp_path / "nodir" / "x.txt", "does not exist"),
                      (tmp_path / "nodir" / "deeper" / "x.txt", "nodir/deeper does not exist"),
                      (tmp_path / "afile" / "x.txt", "afile is a file")):
        with pytest.raises(VOError, match=msg) as e:
            check_output_file(path, "-o")
        assert e.value.path == path


def test_inputs_are_never_overwritten(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    (seq / "images").mkdir(parents=True)
    for name in ("poses.txt", "intrinsics.json", "images/000000.png", "est.txt"):
        (seq / name).write_text("1")
    for name in ("poses.txt", "intrinsics.json", "images/000000.png"):
        with pytest.raises(VOError, match="is an input"):
            check_output_file(seq / name, inputs=[seq], overwrite=True)
    check_output_file(seq / "est.txt", inputs=[seq])        # an earlier output in the folder
    check_output_file(seq / "new.txt", inputs=[seq])        # a new file in it
    (tmp_path / "link.txt").symlink_to(seq / "poses.txt")
    with pytest.raises(VOError, match="is an input"):
        check_output_file(tmp_path / "link.txt", inputs=[seq])
    with pytest.raises(VOError, match="is an input"):
        check_output_file(seq / "est.txt", inputs=[seq / "est.txt"])


def test_overwrite_only_for_own_outputs(tmp_path: Path) -> None:
    mine = tmp_path / "notes.md"
    mine.write_text("# my notes\n")
    traj = tmp_path / "t.txt"
    traj.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    own = loads_as(Trajectory.load)
    with pytest.raises(VOError, match="--overwrite"):
        check_output_file(mine, overwrite=False, replaceable=own, kind="trajectory")
    check_output_file(mine, overwrite=True, replaceable=own)
    check_output_file(traj, overwrite=False, replaceable=own)
    check_output_file(mine)  # a command without --overwrite (plots, tables) replaces files


def test_output_dir_and_plot_rules(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    assert check_output_dir(tmp_path / "new") == tmp_path / "new"
    with pytest.raises(VOError, match="is a file"):
        check_output_dir(tmp_path / "afile")
    with pytest.raises(VOError, match="does not exist"):
        check_output_dir(tmp_path / "nodir" / "out")
    with pytest.raises(VOError, match="input folder"):
        check_output_dir(tmp_path, inputs=[tmp_path])
    check_plot_file(tmp_path / "p.svg")
    with pytest.raises(VOError, match="figure"):
        check_plot_file(tmp_path / "p.txt")

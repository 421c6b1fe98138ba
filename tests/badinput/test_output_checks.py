"""vo.fileio's output checks, called by every command before its work starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from vo.errors import VOError
from vo.fileio import (
    check_output_dir,
    check_output_file,
    check_plot_file,
    is_matplotlib_figure,
    json_with,
    loads_as,
    starts_with,
)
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
    check_output_file(mine)  # overwrite=None: no such rule (every command passes its flag)


def test_side_outputs_replace_only_their_own_kind(tmp_path: Path) -> None:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    for ext in ("png", "pdf", "svg"):
        fig = plt.figure()
        fig.savefig(tmp_path / f"plot.{ext}")
        plt.close(fig)
        assert is_matplotlib_figure(tmp_path / f"plot.{ext}")
        check_plot_file(tmp_path / f"plot.{ext}")              # an earlier plot: replaced
    cv2.imwrite(str(tmp_path / "photo.png"), np.full((8, 8, 3), 90, np.uint8))
    assert not is_matplotlib_figure(tmp_path / "photo.png")
    with pytest.raises(VOError, match="--overwrite"):
        check_plot_file(tmp_path / "photo.png")
    check_plot_file(tmp_path / "photo.png", overwrite=True)

    (tmp_path / "r.json").write_text('{"gt": "a", "est": "b", "ate": {}}')
    (tmp_path / "u.json").write_text('{"gt": "a"}')
    (tmp_path / "l.json").write_text('["gt", "est", "ate"]')
    rep = json_with("gt", "est", "ate")
    assert rep(tmp_path / "r.json") and not rep(tmp_path / "u.json")
    assert not rep(tmp_path / "l.json") and not rep(tmp_path / "missing.json")
    assert json_with(format="kartvo-x/1")(tmp_path / "r.json") is False

    (tmp_path / "t.csv").write_text("index,derived,manual\n0,0.1,0.2\n")
    (tmp_path / "p.ply").write_bytes(b"ply\nformat ascii 1.0\ncomment kartvo\n")
    assert starts_with("index,derived,")(tmp_path / "t.csv")
    assert not starts_with("i,j,")(tmp_path / "t.csv")
    assert starts_with("ply\n", b"comment kartvo")(tmp_path / "p.ply")
    assert not starts_with("ply\n", b"comment kartvo")(tmp_path / "t.csv")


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

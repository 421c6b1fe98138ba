"""Bad input on real data from the issue: chessboard photos with the wrong --board, and real
files given where another kind is expected."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest

from tests.conftest import dataset
from vo.cli import main


@pytest.mark.timeout(120)
def test_calibrate_wrong_board_one_warning_and_the_hint(tmp_path: Path, capsys, caplog) -> None:
    """Udacity's boards have 9x6 inner corners; with --board 7x5 the 20 photos gave 19 warnings
    and no hint. Five of them (to keep the test short): at most one warning, and the one-line
    error says that --board counts inner corners."""
    src = sorted(dataset("chessboard_udacity_carnd").joinpath("images").glob("*.jpg"))[:5]
    d = tmp_path / "boards"
    d.mkdir()
    for f in src:
        shutil.copy(f, d / f.name)
    with caplog.at_level(logging.WARNING):
        rc = main(["calibrate", str(d), "--board", "7x5", "-o", str(tmp_path / "c.yaml")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1 and err[0].startswith("kartvo: error:")
    assert "INNER corners" in err[0] and "9x6" in err[0]
    assert len([r for r in caplog.records if r.levelno >= logging.WARNING]) <= 1
    assert not (tmp_path / "c.yaml").exists()


def test_real_png_as_ground_truth(tmp_path: Path, capsys) -> None:
    """The issue's case: a PNG given to `kartvo eval` said 'cannot read: UnicodeDecodeError'."""
    img = dataset("kitti06_vo") / "images" / "000000.png"
    gt = dataset("kitti06_vo") / "poses.txt"
    assert main(["eval", str(img), str(gt)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"kartvo: error: {img}: not a trajectory file (an image); expected TUM or "
                   "KITTI text")


def test_real_labels_as_trajectory_and_trajectory_as_labels(tmp_path: Path, capsys) -> None:
    labels = dataset("lanes_udacity_p1") / "labels.json"
    gt = dataset("kitti06_vo") / "poses.txt"
    assert main(["eval", str(labels), str(gt)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "labels.json" in err and "columns" in err
    assert main(["lane", "eval", str(gt), str(labels)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "poses.txt" in err and "not valid JSON" in err

"""`kartvo eval` end to end: output, JSON, and one-line errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dataset
from vo.cli import main as kartvo
from vo.trajectory import Trajectory

KARTVO = Path(sys.executable).with_name("kartvo")


def test_eval_kitti_files(tmp_path: Path, capsys):
    gt_f = dataset("kitti06_vo") / "poses.txt"
    gt = Trajectory.load(gt_f)
    P = gt.poses.copy()
    P[:, :3, 3] *= 0.5  # monocular estimate: wrong scale
    Trajectory(gt.timestamps, P).to_kitti(tmp_path / "est.txt")
    rc = kartvo(["eval", str(gt_f), str(tmp_path / "est.txt"), "--json",
                 str(tmp_path / "r.json"), "-q"])
    out = capsys.readouterr().out
    assert rc == 0 and "ATE" in out and "RPE" in out and "t_rel" in out and "note:" in out
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["ate"]["rmse"] < 1e-6 and r["scale"] == pytest.approx(2.0)
    assert r["associated_by"] == "index" and r["n_poses"] == 51


@pytest.mark.parametrize("content,expect", [
    ("1 2 3\n", "3 columns"),
    ("", "no data lines"),
    ("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 nan\n", "non-finite"),
])
def test_eval_bad_file_one_line_no_traceback(tmp_path: Path, content: str, expect: str):
    bad = tmp_path / "bad.txt"
    bad.write_text(content)
    gt = dataset("kitti06_vo") / "poses.txt"
    p = subprocess.run([str(KARTVO), "eval", str(gt), str(bad)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kartvo: error:") and expect in lines[0]
    assert str(bad) in lines[0] and "Traceback" not in p.stderr


def test_eval_mismatched_counts(tmp_path: Path, capsys):
    gt = dataset("kitti06_vo") / "poses.txt"
    Trajectory.load(gt).subset(np.arange(40)).to_kitti(tmp_path / "short.txt")
    rc = kartvo(["eval", str(gt), str(tmp_path / "short.txt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "51 ground-truth poses but 40" in err[0]
    rc = kartvo(["eval", str(gt), str(tmp_path / "missing.txt")])
    assert rc == 2 and "file not found" in capsys.readouterr().err


def test_eval_tum_by_timestamp(tmp_path: Path, capsys):
    """100 Hz mocap GT against a 30 Hz per-frame trajectory: associated by nearest time."""
    from vo.sources import open_source

    d = dataset("tum_fr1_rpy_vo")
    per_frame = open_source(d).groundtruth  # GT interpolated at the 150 frame times
    per_frame.to_tum(tmp_path / "frames.txt")
    rc = kartvo(["eval", str(d / "groundtruth.txt"), str(tmp_path / "frames.txt"), "--align",
                 "se3", "--json", str(tmp_path / "r.json"), "-q"])
    assert rc == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["associated_by"] == "time" and r["n_poses"] == 150
    assert r["ate"]["rmse"] < 0.005  # interpolated vs nearest sample (<= 5 ms apart)
    assert "matched by time" in capsys.readouterr().out

"""`kartvo odometry` and `kartvo compare` end to end (short runs on kitti06_vo)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.conftest import dataset
from vo.cli import main as kartvo
from vo.trajectory import Trajectory


def test_odometry_writes_one_pose_per_frame(tmp_path, capsys):
    out = tmp_path / "est.txt"
    plot = tmp_path / "traj.png"
    rc = kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(out), "--max-frames", "12",
                 "--plot", str(plot), "-q"])
    assert rc == 0
    tr = Trajectory.load(out)
    assert len(tr) == 12
    text = capsys.readouterr().out
    assert "12 frames" in text and "ms/frame" in text and "failures: 0" in text
    assert "ATE (Sim(3)-aligned)" in text
    ate = float(text.split("ATE (Sim(3)-aligned) ")[1].split(" m")[0])
    # measured 0.0083 m; 12-frame runs from starts 0-5: 0.0083 0.0069 0.0098 0.0098 0.0142
    # 0.0152 m (std 0.0033): 0.0083 + 2 x 0.0033 = 0.015, and the 0.0152 of start 5 inside
    assert ate < 0.02
    assert plot.stat().st_size > 10_000


def test_odometry_kitti_format_config_and_options(tmp_path, capsys):
    cfg = tmp_path / "vo.toml"
    cfg.write_text('[vo]\nfeatures = "orb"\nmatcher = "klt"\nn_features = 600\n')
    out = tmp_path / "est.kitti"
    rc = kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(out), "--format", "kitti",
                 "--config", str(cfg), "--max-frames", "8", "--camera-height", "1.65", "-q"])
    assert rc == 0
    assert len(Trajectory.from_kitti(out)) == 8
    text = capsys.readouterr().out
    assert "orb+klt" in text and "metric scale" in text


@pytest.mark.parametrize("args,msg", [
    (["--ratio", "0.3"], "ratio"),
    (["--max-frames", "0"], "max-frames"),
    (["--camera", "left"], "kart recording"),
])
def test_odometry_user_errors_are_one_line(tmp_path, capsys, args, msg):
    rc = kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(tmp_path / "x.txt"), *args])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error:") and msg in err and "Traceback" not in err
    assert not (tmp_path / "x.txt").exists()


def test_odometry_missing_source_and_bad_config(tmp_path, capsys):
    assert kartvo(["odometry", str(tmp_path / "nope"), "-o", str(tmp_path / "x.txt")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("features = [")
    assert kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(tmp_path / "x.txt"),
                   "--config", str(bad)]) == 2
    assert "TOML" in capsys.readouterr().err


@pytest.mark.slow
def test_compare_writes_table_csv_and_plot(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = kartvo(["compare", str(dataset("kitti06_vo")), "-o", str(out), "--max-frames", "10",
                 "-q"])
    assert rc == 0
    rows = list(csv.DictReader((out / "compare.csv").open()))
    names = {r["variant"] for r in rows}
    assert {"orb+bf", "orb+flann", "orb+klt", "sift+bf", "sift+flann", "sift+klt"} <= names
    assert any("ratio 0.6" in n for n in names) and any("ratio 0.9" in n for n in names)
    for r in rows:
        assert float(r["ate_sim3_m"]) < 0.5
        assert float(r["ms_per_frame"]) > 0
    assert "| variant |" in (out / "compare.md").read_text()
    assert (out / "trajectories.png").stat().st_size > 10_000


def test_kart_recording_camera_option_and_demo_stage(tmp_path, capsys):
    from tests.conftest import REPO
    from vo.demo import DemoContext
    from vo.demo_stage import stage

    rec = REPO / "datasets" / "kart_sample"          # 20 synthetic frames, 320x180, 7.6 m
    if not (rec / "COMPLETE").exists():
        pytest.skip("datasets/kart_sample is absent")
    out = tmp_path / "kart.txt"
    assert kartvo(["odometry", str(rec), "--camera", "centre", "-o", str(out), "-q"]) == 0
    assert len(Trajectory.load(out)) == 20
    sec = stage(DemoContext(rec, tmp_path / "demo", quick=True))
    assert sec.ok and sec.metrics["frames"] == 20
    assert sec.metrics["ATE % of path"] < 2.0                # measured 0.6 % (0.047 m)
    assert all(f.exists() and f.stat().st_size > 5_000 for f in sec.figures)


def test_corrupt_png_mid_sequence_keeps_one_kitti_line_per_input_frame(tmp_path, capsys):
    """A corrupt image is skipped with a warning, and its pose is interpolated, so a KITTI output
    still pairs with the ground truth line by line (as evo does)."""
    import shutil

    src = dataset("kitti06_vo")
    seq = tmp_path / "seq"
    (seq / "images").mkdir(parents=True)
    shutil.copy(src / "intrinsics.json", seq)
    for i in range(8):
        shutil.copy(src / "images" / f"{i:06d}.png", seq / "images")
    (seq / "images" / "000004.png").write_bytes(b"not a png")
    out = tmp_path / "est.txt"
    assert kartvo(["odometry", str(seq), "-o", str(out), "--format", "kitti", "-q"]) == 0
    printed = capsys.readouterr().out
    assert "unreadable frames: 1" in printed
    est = Trajectory.from_kitti(out)
    gt = Trajectory.from_kitti(src / "poses.txt")
    assert len(est) == 8
    # the filled pose lies between its neighbours (interpolated, not a copy or the origin)
    p = est.positions
    assert 0 < (p[4] - p[3]) @ (p[5] - p[3]) < (p[5] - p[3]) @ (p[5] - p[3])
    from vo.evaluate import ate

    assert ate(gt.subset(np.arange(8)), est, "sim3").rmse < 0.05

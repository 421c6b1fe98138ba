"""Reading kart recordings back (vo.sources.kartlog), with and without ground truth."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from vo.errors import VOError
from vo.sim.record import render_recording
from vo.sources import detect_source_type, open_source


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("kl") / "rec"
    return render_recording(track="utrack", laps=1, seed=5, out=out, progress=False, width=212,
                            height=120, nuisances="none", max_frames=5)


def test_reads_frames_gt_controls(rec):
    assert detect_source_type(rec) == "kartlog"
    src = open_source(rec)
    assert len(src) == 5 and src.camera.width == 212
    frames = list(src)
    assert [f.index for f in frames] == list(range(5))
    assert frames[0].image.shape == (120, 212, 3)
    gt = src.groundtruth
    assert len(gt) == 5 and np.allclose(gt.poses[3], frames[3].gt_pose)
    assert set(src.controls) == {"timestamp", "steer", "throttle", "brake"}
    assert all(len(v) == 5 for v in src.controls.values())
    assert np.allclose(src.controls["timestamp"], [f.timestamp for f in frames])
    lanes = src.lanes
    assert len(lanes) == 5 and lanes[0]["file"] == "centre/images/000000.png"
    assert len(src.lateral["lateral_offset_cm"]) == 5
    left = open_source(rec, cam="left")
    assert left.camera.width == 106 and not np.allclose(left.groundtruth.poses, gt.poses)


def test_real_recording_without_groundtruth(rec, tmp_path):
    real = tmp_path / "real"
    shutil.copytree(rec, real)
    shutil.rmtree(real / "groundtruth")
    (real / "recording.json").unlink()
    (real / "COMPLETE").unlink()
    assert detect_source_type(real) == "kartlog"
    src = open_source(real)
    assert src.groundtruth is None and src.lanes is None and len(src) == 5
    assert all(f.gt_pose is None for f in src)
    assert len(src.controls["steer"]) == 5


def test_interrupted_render_reads_what_exists(rec, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(rec, part)
    (part / "COMPLETE").unlink()
    (part / "centre" / "images" / "000004.png").unlink()
    src = open_source(part)
    assert len(src) == 4 and len(src.groundtruth) == 4


def test_bad_input(rec, tmp_path):
    with pytest.raises(VOError, match="camera"):
        open_source(rec, cam="roof")
    bad = tmp_path / "bad"
    shutil.copytree(rec, bad)
    (bad / "centre" / "intrinsics.json").write_text("{")
    with pytest.raises(VOError, match="intrinsics"):
        open_source(bad)


def test_synthetic_source():
    src = open_source("synthetic:utrack?frames=3&nuisances=none&width=212&height=120&seed=5")
    assert len(src) == 3 and len(src.groundtruth) == 3
    f = next(iter(src))
    assert f.image.shape == (120, 212, 3) and f.gt_pose is not None
    with pytest.raises(VOError, match="unknown synthetic-source option"):
        open_source("synthetic:utrack?bogus=1")
    with pytest.raises(VOError, match="unknown track"):
        open_source("synthetic:moon")


def test_committed_sample_reads():
    from pathlib import Path

    sample = Path(__file__).resolve().parents[2] / "datasets" / "kart_sample"
    src = open_source(sample)
    assert len(src) == 20 and src.camera.width == 320
    assert len(src.groundtruth) == 20 and (sample / "COMPLETE").exists()
    assert all(e["left"] is not None and e["right"] is not None for e in src.lanes)
    side = open_source(sample, cam="left")
    assert next(iter(side)).image.shape == (90, 160, 3)


def test_committed_sample_matches_the_renderer():
    """The sample is what this renderer draws (regenerate it — CARD.md — after world changes)."""
    import json
    from pathlib import Path

    import cv2

    from vo.sim.nuisances import Nuisances
    from vo.sim.scene import SIM_VERSION, make_scene

    sample = Path(__file__).resolve().parents[2] / "datasets" / "kart_sample"
    st = json.loads((sample / "recording.json").read_text())["settings"]
    assert st["sim_version"] == SIM_VERSION, "datasets/kart_sample is from another sim_version"
    sc = make_scene(track=st["track"], laps=st["laps"], seed=st["seed"], fps=st["fps"],
                    speed=st["speed"], width=st["width"], height=st["height"],
                    max_frames=st["max_frames"], nuisances=Nuisances(**st["nuisances"]))
    for cam in ("centre", "right"):
        a = sc.render(11, cam).astype(np.int16)
        b = cv2.imread(str(sample / cam / "images" / "000011.png")).astype(np.int16)
        assert np.abs(a - b).mean() < 0.5

"""VO on a rendered one-lap UTrack recording (issue 3's must-show): SIFT+BF reaches a Sim(3) ATE
of at most 0.5 % of the lap length. The recording (demo spacing: 10 frames/s at 4 m/s, 848x480
centre camera, default nuisances incl. camera vibration) is rendered once into the kartvo cache.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from vo.config import VOConfig
from vo.evaluate import ate
from vo.odometry import run_vo
from vo.sources import open_source

pytestmark = pytest.mark.slow


def _one_lap() -> Path:
    from vo.demo import cache_dir
    from vo.sim.record import render_recording

    out = cache_dir() / "vo-test-utrack-1lap-seed5"
    if not (out / "COMPLETE").exists():
        render_recording(track="utrack", laps=1, seed=5, out=out, cameras=("centre",),
                         progress=False)
    return out


def test_sift_bf_on_one_rendered_lap_within_half_a_percent() -> None:
    src = open_source(_one_lap(), cam="centre")
    frames = list(src)
    res = run_vo(frames, src.camera, VOConfig(features="sift", matcher="bf"))
    gt = src.groundtruth
    assert gt is not None and len(res.trajectory) == len(frames) == len(gt)
    lap = gt.path_length()
    assert 95.0 < lap < 110.0                   # the ego lane of the utrack oval: 101.6 m
    e = ate(gt, res.trajectory, "sim3").rmse
    assert e <= 0.005 * lap, f"ATE {e:.3f} m = {100 * e / lap:.2f} % of {lap:.1f} m"


def test_sift_bf_keeps_its_scale_when_the_map_runs_thin() -> None:
    """Clockwise UTrack at 15 frames/s: SIFT finds few map points here (PnP fails on ~10 % of
    the frames). Before the motion-model fallback and the rotation-case fix the scale collapsed
    18x in one frame (a rotation-only E-matrix gave a zero step, and the constant-velocity model
    took it): ATE 13.4 % of the path. Measured now 0.51 % (1.32 % before the track fusion)."""
    from vo.demo import cache_dir
    from vo.sim.record import render_recording

    out = cache_dir() / "vo-test-utrack-cw-15fps-seed14"
    if not (out / "COMPLETE").exists():
        render_recording(track="utrack", laps=0.5, seed=14, fps=15, speed=3.0, max_frames=150,
                         direction="cw", out=out, cameras=("centre",), progress=False)
    src = open_source(out, cam="centre")
    res = run_vo(list(src), src.camera, VOConfig(features="sift", matcher="bf"))
    gt = src.groundtruth
    e = ate(gt, res.trajectory, "sim3").rmse
    assert e <= 0.03 * gt.path_length(), f"{100 * e / gt.path_length():.2f} % of the path"
    assert not res.stats.failed

"""VO on a rendered one-lap UTrack recording (issue 3's must-show): SIFT+BF reaches a Sim(3) ATE
of at most 0.5 % of the lap length. The recording (demo spacing: 10 frames/s at 4 m/s, 848x480
centre camera, default nuisances incl. camera vibration) is rendered once into the kartvo cache.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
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
    took it): ATE 13.4 % of the path. Measured now 0.69 % (1.32 % before the track fusion).
    The run is chaotic: from start frames 0, 5, 10, 15, 20 it scores 0.69 1.99 0.12 0.11
    0.16 % (std 0.72 %), so the bound is 0.69 + 2 x 0.72 ~ 2.2 %, rounded up to 2.5 %."""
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
    assert e <= 0.025 * gt.path_length(), f"{100 * e / gt.path_length():.2f} % of the path"
    assert not res.stats.failed


def _step_scale(gt, traj) -> np.ndarray:
    """Estimated / true length of each step, after the Sim(3) alignment (1 = right scale)."""
    al = ate(gt, traj, "sim3").alignment
    est = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1) * al.scale
    true = np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)
    return est / np.maximum(true, 1e-9)


def test_map_restart_keeps_the_scale(caplog) -> None:
    """20 frames (8 m) cut out of the rendered lap: nothing of the keyframe is seen after the
    gap, three frames are filled and the map restarts. The new map's first baseline is the
    distance covered at the speed before the loss (restart_scale_from_motion); before, it got
    the old map's median depth, and the scale jumped by the ratio of the two scenes' depths."""
    gap = 55
    ids = [i for i in range(gap - 40, gap + 60) if not gap <= i < gap + 20]
    src = open_source(_one_lap(), cam="centre", indices=ids)
    with caplog.at_level(logging.INFO, logger="vo.odometry"):
        res = run_vo(list(src), src.camera, VOConfig())
    assert "map restarted" in caplog.text
    assert len(res.stats.failed) == 3
    r = _step_scale(src.groundtruth, res.trajectory)
    k = ids.index(gap + 20)               # first frame after the gap
    jump = np.median(r[k + 5:]) / np.median(r[:k - 1])
    # measured 0.965; over gaps at frames 40, 55, 70, 85, 100 (clips from 40 before to 60
    # after): 1.094 0.965 0.992 0.941 0.966 (std 0.058; 0.035 + 2 x 0.058 = 0.15). With the
    # old depth rule (restart_scale_from_motion=False): 1.382 1.511 1.334 1.025 0.950.
    # Sim(3) ATE of these clips: 4.8-6.2 % of the path either way, from the 8 m the filled
    # frames cannot know about.
    assert abs(jump - 1) <= 0.2, f"scale after / before the restart {jump:.3f}"

"""Loop closure on rendered kart recordings with ground truth (groundtruth/revisits.csv): VLAD
candidates + geometric verification find the revisits, no false loop is accepted, and the Sim(3)
pose graph brings the ATE down.

To keep CI time in bounds the tests run the VO on the first lap and a part of the second
(UTrack frames 0-340 of 508, circuit 0-480 of 783); the whole two-lap figures are in
`bench/posegraph_bench.py --offline`. Measured on the full two laps (SIFT+BF VO, MapConfig
defaults): UTrack demo recording (seed 1) 125/125 revisit keyframes with a verified loop, 0 false
of 133, Sim(3) ATE 0.386 -> 0.091 m (23 %); circuit seed 1: 213/213, 0 false of 216,
0.609 -> 0.109 m (18 %). On the parts these tests run: UTrack 31/31, 0 false of 38 (rotation error
median 0.043 deg, max 0.98), ATE 0.377 -> 0.0695 m (18.4 %); circuit 47/47, 0 false of 50
(median 0.036, max 0.13 deg), 0.498 -> 0.0889 m (17.9 %).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from mapping.closure import close_loops
from mapping.config import MapConfig
from mapping.loops import find_loops, score_loops
from vo.odometry_report import score
from vo.trajectory import Trajectory


def rendered(track: str, seed: int) -> Path:
    """A cached two-lap recording (UTrack seed 1 is the demo's; others centre camera only)."""
    from vo.demo import cache_dir, ensure_recording
    from vo.sim.record import render_recording

    if (track, seed) == ("utrack", 1):
        return ensure_recording(quick=False)
    out = cache_dir() / f"loops-{track}-2lap-seed{seed}"
    if not (out / "COMPLETE").exists():
        render_recording(track=track, laps=2, seed=seed, out=out, cameras=("centre",),
                         progress=False)
    return out


def revisit_frames(rec: Path, stop: int) -> np.ndarray:
    with open(rec / "groundtruth" / "revisits.csv", newline="") as f:
        rows = [int(r["index"]) for r in csv.DictReader(f)]
    return np.array([r for r in rows if r < stop], dtype=np.int64)


def run_vo_on(rec: Path, stop: int):
    from vo.config import VOConfig
    from vo.odometry import run_vo
    from vo.sources import open_source

    src = open_source(rec, cam="centre", frames=slice(0, stop))
    res = run_vo(iter(src), src.camera, VOConfig(features="sift", matcher="bf"))
    return src, res


@pytest.mark.slow
@pytest.mark.parametrize("track, seed, stop", [("utrack", 1, 340), ("circuit", 1, 480)])
def test_loops_found_verified_and_closed(track, seed, stop):
    rec = rendered(track, seed)
    src, res = run_vo_on(rec, stop)
    gt = src.groundtruth
    snap = res.map
    cfg = MapConfig()
    search = find_loops(snap, cfg)
    sc = score_loops(snap, search.loops, gt.poses, revisit_frames(rec, stop))
    assert sc.revisit_keyframes >= 20
    # recall of the revisits at keyframes; measured 1.0 on both full two-lap runs
    assert sc.recall >= 0.9, (sc.found, sc.revisit_keyframes)
    assert sc.false_loops == 0, (sc.rot_err_deg.max(), sc.trans_err_m.max())
    # the verified relative poses are good to a fraction of a degree (full UTrack run: median
    # 0.037 deg, max 0.94 deg)
    assert np.median(sc.rot_err_deg) < 0.5
    closed = close_loops(snap, search.loops, cfg)
    before = score(gt, res.trajectory).ate_sim3
    after = score(gt, Trajectory(res.trajectory.timestamps, closed.poses)).ate_sim3
    assert after <= 0.4 * before, (before, after)
    # every frame keeps a pose, loop-closed frames stay attached to their keyframes
    assert closed.poses.shape == (len(res.trajectory), 4, 4)
    # --offline: global BA after the loops; the bar for renders is 0.1 % of the path.
    # Measured on these parts: UTrack 0.0542 m of 135.6 m (0.040 %), circuit 0.0752 m of
    # 191.6 m (0.039 %); full two laps 0.028 % / 0.023 % (bench/posegraph_bench.py --offline)
    from mapping.offline import global_bundle_adjustment

    ba = global_bundle_adjustment(snap, closed, cfg)
    s_ba = score(gt, Trajectory(res.trajectory.timestamps, ba.poses))
    assert s_ba.ate_sim3 <= 0.001 * s_ba.gt.path_length(), (s_ba.ate_sim3, after)
    print(f"{track}: revisit keyframes {sc.revisit_keyframes}, found {sc.found}, loops "
          f"{sc.loops}, false {sc.false_loops}, rot err median {np.median(sc.rot_err_deg):.3f} "
          f"max {sc.rot_err_deg.max():.3f} deg, ATE {before:.4f} -> {after:.4f} "
          f"({after / before:.3f}), down-weighted {closed.result.loops.n_downweighted}, "
          f"offline {s_ba.ate_sim3:.4f} m of {s_ba.gt.path_length():.1f} m")

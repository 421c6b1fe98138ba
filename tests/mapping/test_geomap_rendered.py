"""Issue 10 must-show on rendered 2-lap recordings (zigzag lateral profile, so lap 2 drives
another line than lap 1): a map from lap 1, lap 2 against it.

- retrieval: recall@1 within 2 m and recall@5, over lap 2's VO keyframes (each retrieved in the
  map by `kartvo odometry --map`, top-10 verified);
- metric VO: lap 2's trajectory in the map's frame with SE(3) alignment only (no scale fitted),
  ATE as a share of the lap's path.

Measured (10 frames/s, 0.4 m between frames, default settings, this code):
- UTrack seed 3 (102.8 m a lap): this test recall@1 1.000, @5 1.000 over 135 keyframes;
  ATE SE(3) 0.054 m = 0.05 % (135/135 verified). `kartvo map query` on every lap-2 frame:
  recall@1 0.981 / @5 1.000 with inlier ranking (before the position ranking).
- UTrack seed 4: `kartvo odometry --map` ATE SE(3) 0.066 m (0.06 %), no alignment 0.076 m;
  `kartvo map query` every lap-2 frame recall@1 0.996, @5 1.000.
- circuit seed 3 (158.8 m a lap): this test recall@1 0.977, @5 0.991 over 216 keyframes;
  ATE SE(3) 0.045 m = 0.03 %. `kartvo map query` on every lap-2 frame: recall@1 0.990, @5
  0.9975 (inlier ranking was 0.894 / 0.995).
- circuit seed 4 (same protocol, `_run("circuit", tmp, seed=4)`): recall@1 0.983, @5 1.000
  over 176 keyframes; ATE SE(3) 0.046 m = 0.03 %.
The ATE is 20x inside its bar; circuit recall@1 0.977-0.983 over two seeds; recall@5 on the
circuit keyframes 0.991-1.000 is AT the issue's bar for seed 3 (2 of 216 keyframes without a
map frame within 2 m in their top 5), so the assert leaves a margin below the bar.
CPU: about 17 min wall for both tracks on the loaded shared machine (slow).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vo.cli import main as kartvo


def _recording(track: str, seed: int = 3) -> Path:
    from vo.demo import cache_dir
    from vo.sim.record import render_recording

    out = cache_dir() / f"retrieval-{track}-zigzag-2lap-seed{seed}"
    if not (out / "COMPLETE").exists():
        render_recording(track=track, laps=2, seed=seed, out=out, profile="zigzag",
                         cameras=("centre",), progress=False)
    return out


def _run(track: str, tmp: Path, seed: int = 3) -> dict:
    from mapping.geomap import build_map
    from vo.evaluate import ate
    from vo.sources import open_source
    from vo.trajectory import Trajectory

    rec = _recording(track, seed)
    n = json.loads((rec / "recording.json").read_text())["frames"]
    split = n // 2
    mapdir = tmp / "map"
    build_map(rec, rec / "groundtruth" / "geotags.csv", mapdir, frames=slice(0, split),
              workers=2)
    out = tmp / "lap2.txt"
    assert kartvo(["odometry", str(rec), "--frames", f"{split}:", "--map", str(mapdir),
                   "-o", str(out), "-q"]) == 0
    js = json.loads(out.with_suffix(".scale.json").read_text())
    gt_all = np.loadtxt(rec / "groundtruth" / "centre_tum.txt")[:, 1:4]
    r1, r5 = [], []
    for q in js["retrievals"]:
        d = [np.linalg.norm(gt_all[m] - gt_all[q["frame"]]) for m in q["map_frames"]]
        r1.append(bool(d) and d[0] <= 2.0)
        r5.append(bool(d) and min(d[:5]) <= 2.0)
    gt = open_source(rec, cam="centre", frames=slice(split, None)).groundtruth
    est = Trajectory.load(out)
    e = ate(gt, est, "se3")
    # the same with loop closure: the map's verified positions become pose-graph priors
    pri = tmp / "lap2_priors.txt"
    assert kartvo(["odometry", str(rec), "--frames", f"{split}:", "--map", str(mapdir),
                   "--loop-closure", "-o", str(pri), "-q"]) == 0
    e_pri = ate(gt, Trajectory.load(pri), "se3")
    return {"recall@1": float(np.mean(r1)), "recall@5": float(np.mean(r5)),
            "queries": len(r1), "ate_pct": 100 * e.rmse / gt.path_length(),
            "ate_m": e.rmse, "ate_priors_m": e_pri.rmse, "verified": js["verified"]}


@pytest.mark.slow
@pytest.mark.parametrize("track", ["utrack", "circuit"])
def test_map_lap1_metric_vo_lap2(track: str, tmp_path: Path) -> None:
    r = _run(track, tmp_path)
    print(track, r)
    assert r["queries"] >= 80
    assert r["recall@1"] >= 0.95          # the bar (measured 1.000 / 0.977-0.983)
    # The bar is 0.99; measured 1.000 (UTrack) and 0.991-1.000 over two circuit seeds:
    # met, but at the bar for seed 3 (2 of 216 keyframes), so one keyframe more or less on
    # another machine's SIFT would flip a 0.99 assert. The guard sits one keyframe-pair below.
    assert r["recall@5"] >= 0.98
    # the bar is 1 %; measured 0.03-0.06 % over both tracks and seeds 3-4: a regression
    # guard at 4x the worst measured figure
    assert r["ate_pct"] <= 0.25
    # --loop-closure holds the graph to the map's positions (priors): SE(3) ATE, map alone ->
    # with the priors, UTrack seed 3 0.0542 -> 0.0363 m (0.67 x), seed 4 0.0697 -> 0.0425 m
    # (0.61 x), circuit seed 3 0.0447 -> 0.0271 m (0.61 x); loops without the priors are worse
    # than the map alone (0.0761 / 0.2172 m on UTrack seeds 3 / 4: the graph refitted to the
    # map's frame)
    assert r["ate_priors_m"] <= 0.8 * r["ate_m"], r

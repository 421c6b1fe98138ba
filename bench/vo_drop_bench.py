"""Relative scale under irregular frame steps (issue 9, section 1): kitti06 with seeded step
patterns (each step 1, 2 or 3 frames) from several start offsets, the frames given WITHOUT
timestamps (each frame's timestamp is its position in the kept list, so it carries no timing),
against the all-frames runs from the same starts. Prints every run's Sim(3) ATE, the medians,
their ratio and the spread of the ratio over resamplings of the patterns.

    .venv/bin/python bench/vo_drop_bench.py [--patterns 10] [--starts 0,1,2] [--no-read-ahead]
        [--features sift --matcher bf] [--set ratio=0.8] [--json OUT.json]
        [--source RECORDING --cam centre --frames 100] [--save-traj DIR]

Run it under ``OPENCV_FOR_THREADS_NUM=1`` (or other values) to see the thread-count spread.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vo.config import VOConfig  # noqa: E402
from vo.evaluate import ate  # noqa: E402
from vo.odometry import run_vo  # noqa: E402
from vo.sources import open_source  # noqa: E402

DATA = Path(os.environ.get("KARTVO_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def step_pattern(seed: int, start: int, n: int) -> list[int]:
    """Kept frame indices from ``start`` to below ``n``: steps drawn from {1, 2, 3} with a
    seeded generator (the same seed gives the same steps from any start)."""
    rng = np.random.default_rng(seed)
    steps = rng.integers(1, 4, size=n)
    ids, i, k = [], start, 0
    while i < n:
        ids.append(i)
        i += int(steps[k])
        k += 1
    return ids


def run_ids(images: list[np.ndarray], gt: np.ndarray, camera, ids: list[int], cfg: VOConfig,
            read_ahead: bool = True, save: Path | None = None) -> float:
    """Sim(3) ATE (m) of the VO over frames ``ids``, their timestamps the positions 0, 1, ...
    ``save``: also write the frame ids and estimated poses there (``.npz``)."""
    frames = [(float(k), images[i]) for k, i in enumerate(ids)]
    res = run_vo(frames, camera, cfg, read_ahead=read_ahead)
    if save is not None:
        np.savez(save, ids=np.array(ids), poses=res.trajectory.poses)
    return float(ate(gt[ids], res.trajectory.poses, "sim3").rmse)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--patterns", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--starts", default="0,1,2")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--matcher", default="bf")
    ap.add_argument("--no-read-ahead", action="store_true")
    ap.add_argument("--source", type=Path, help="another recording (default: kitti06_vo)")
    ap.add_argument("--cam", default="centre", help="camera of a kart recording")
    ap.add_argument("--frames", type=int, help="use only the first FRAMES frames")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a VOConfig setting (Python literal), e.g. ba_anchors=3")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--save-traj", type=Path, metavar="DIR",
                    help="write each run's frame ids and poses to DIR/<run>.npz")
    a = ap.parse_args(argv)
    if a.source is None:
        src = open_source(DATA / "kitti06_vo")
    else:
        src = open_source(a.source, cam=a.cam)
    frames = list(src)[: a.frames]
    images = [f.image for f in frames]
    gt = src.groundtruth.poses[: len(frames)]
    n = len(images)
    extra = {k: ast.literal_eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    cfg = VOConfig(features=a.features, matcher=a.matcher, **extra)
    starts = [int(s) for s in a.starts.split(",")]
    ra = not a.no_read_ahead
    t0 = time.perf_counter()
    save = a.save_traj
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)

    def where(name: str) -> Path | None:
        return None if save is None else save / f"{name}.npz"

    e_all = {s: run_ids(images, gt, src.camera, list(range(s, n)), cfg, ra, where(f"all-s{s}"))
             for s in starts}
    e_drop: dict[tuple[int, int], float] = {}
    for seed in range(a.seed0, a.seed0 + a.patterns):
        for s in starts:
            e_drop[(seed, s)] = run_ids(images, gt, src.camera, step_pattern(seed, s, n), cfg,
                                        ra, where(f"p{seed}-s{s}"))
            print(f"pattern {seed} start {s}: {e_drop[(seed, s)]:.4f} m", flush=True)
    m_all = float(np.median(list(e_all.values())))
    m_drop = float(np.median(list(e_drop.values())))
    # spread of the ratio: bootstrap over the patterns (whole patterns resampled)
    rng = np.random.default_rng(1)
    seeds = sorted({k[0] for k in e_drop})
    boot = []
    for _ in range(2000):
        pick = rng.choice(seeds, size=len(seeds))
        boot.append(np.median([e_drop[(p, s)] for p in pick for s in starts]) / m_all)
    out = dict(all_frames={str(s): e for s, e in e_all.items()},
               drops={f"{k[0]}:{k[1]}": e for k, e in e_drop.items()},
               median_all=m_all, median_drop=m_drop, ratio=m_drop / m_all,
               ratio_boot_std=float(np.std(boot)), read_ahead=ra, settings=extra,
               opencv_threads=os.environ.get("OPENCV_FOR_THREADS_NUM"),
               seconds=time.perf_counter() - t0)
    print(f"all frames: {', '.join(f'{e:.4f}' for e in e_all.values())} (median {m_all:.4f} m)")
    print(f"drops: median {m_drop:.4f} m, {len(e_drop)} runs, range "
          f"{min(e_drop.values()):.4f}-{max(e_drop.values()):.4f}")
    print(f"ratio {m_drop / m_all:.3f} (bootstrap std over patterns {np.std(boot):.3f}), "
          f"{out['seconds']:.0f} s")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Pose-graph optimisation time: 1 000, 5 000 and 20 000 poses with loops, plus the real KITTI 00
graph (4 541 poses), batch LM with the Cauchy kernel (mapping.posegraph.optimise, MapConfig
defaults) and, in the same run, GTSAM's bare LM on the same factor graph (what the wrapper adds:
graph building, the rejection pass, residual bookkeeping) and ISAM2 fed vertex by vertex.

Graphs: mapping.graphsim.drift_graph (0.15 deg + 2 cm drift per step, loops every 5th frame at
revisits within 2 m, 10 % wrong loops) over a multi-lap drive (laps of 500 poses, 1 m apart, around
an 80 m x 50 m ellipse, the lateral line varying by up to 0.5 m from lap to lap) and over KITTI 00.

    .venv/bin/python bench/posegraph_bench.py [--sizes 1000 5000 20000] [--no-isam2]

Prints wall and CPU seconds (the machine may be shared: CPU time is this process's), the
iterations and the ATE before/after. Target (issue 11): <= 1 s for 5 000 poses.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mapping.config import MapConfig  # noqa: E402
from mapping.graphsim import drift_graph  # noqa: E402
from mapping.posegraph import _lm, _values, build_factor_graph, optimise  # noqa: E402
from vo.evaluate import ate  # noqa: E402


def laps_trajectory(n: int, lap: int = 500, seed: int = 0) -> np.ndarray:
    """Camera-to-world poses (camera z forward along the drive, y down) of a multi-lap drive."""
    rng = np.random.default_rng(seed)
    n_laps = int(np.ceil(n / lap))
    wobble = rng.uniform(-0.5, 0.5, n_laps)
    th = np.linspace(0, 2 * np.pi * n_laps, n_laps * lap, endpoint=False)[:n]
    k = np.minimum((th // (2 * np.pi)).astype(int), n_laps - 1)
    a, b = 40.0 + wobble[k], 25.0 + wobble[k]
    x, z = a * np.cos(th), b * np.sin(th)
    dx, dz = -a * np.sin(th), b * np.cos(th)
    fwd = np.stack([dx, np.zeros(n), dz], 1)
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    down = np.array([0.0, 1.0, 0.0])
    right = np.cross(down, fwd)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = right, down, fwd
    T[:, :3, 3] = np.stack([x, np.zeros(n), z], 1)
    return T


def bench_one(name: str, truth: np.ndarray, isam2: bool) -> list[str]:
    cfg = MapConfig()
    d = drift_graph(truth, seed=1, wrong_fraction=0.1)
    g = d.graph
    c0, t0 = time.process_time(), time.perf_counter()
    res = optimise(g, cfg)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    graph = build_factor_graph(g, "cauchy", cfg.cauchy_k(6))
    init = _values(g)
    c1, t1 = time.process_time(), time.perf_counter()
    _, it_bare = _lm(graph, init, cfg)
    wall_b, cpu_b = time.perf_counter() - t1, time.process_time() - c1
    a0 = ate(truth, g.poses, "se3").rmse
    a1 = ate(truth, res.poses, "se3").rmse
    lr = res.loops
    nt = d.n_true_loops
    rows = [f"| {name} | {len(truth)} | {nt}+{g.n_loops - nt} | {wall:.2f} | {cpu:.2f} | "
            f"{res.iterations} | {wall_b:.2f} | {cpu_b:.2f} | {cpu / max(cpu_b, 1e-9):.2f} | "
            f"{a0:.2f} -> {a1:.2f} | {int(lr.downweighted[nt:].sum())}/{g.n_loops - nt}, "
            f"{int(lr.downweighted[:nt].sum())} true |"]
    if isam2:
        c2, t2 = time.process_time(), time.perf_counter()
        ri = optimise(g, cfg, method="isam2")
        rows.append(f"| {name} ISAM2 | {len(truth)} | | {time.perf_counter() - t2:.2f} | "
                    f"{time.process_time() - c2:.2f} | {ri.iterations} updates | | | | "
                    f"{a0:.2f} -> {ate(truth, ri.poses, 'se3').rmse:.2f} | "
                    f"{int(ri.loops.downweighted[nt:].sum())}/{g.n_loops - nt} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 20000])
    ap.add_argument("--no-isam2", action="store_true")
    ap.add_argument("--no-kitti", action="store_true")
    args = ap.parse_args()
    print("| graph | poses | loops (true+wrong) | wall s | CPU s | LM iterations | bare LM wall "
          "s | bare LM CPU s | CPU ratio wrapper/bare | ATE m | wrong down-weighted |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        for row in bench_one(f"laps {n}", laps_trajectory(n), not args.no_isam2 and n <= 5000):
            print(row, flush=True)
    if not args.no_kitti:
        from tests.conftest import data_root
        from vo.trajectory import Trajectory

        f = data_root() / "gt_trajectories_only" / "kitti_00_poses.txt"
        if f.exists():
            for row in bench_one("KITTI 00", Trajectory.from_kitti(f).poses, False):
                print(row, flush=True)


if __name__ == "__main__":
    main()

"""Pose-graph optimisation time: 1 000, 5 000 and 20 000 poses with loops, plus the real KITTI 00
graph (4 541 poses), batch LM with the Cauchy kernel (mapping.posegraph.optimise, MapConfig
defaults) and, in the same run, GTSAM's bare LM on the same factor graph (what the wrapper adds:
graph building, the rejection pass, residual bookkeeping) and ISAM2 fed vertex by vertex.

Graphs: mapping.graphsim.drift_graph (0.15 deg + 2 cm drift per step, loops every 5th frame at
revisits within 2 m, 10 % wrong loops) over a multi-lap drive (laps of 500 poses, 1 m apart, around
an 80 m x 50 m ellipse, the lateral line varying by up to 0.5 m from lap to lap) and over KITTI 00.

    .venv/bin/python bench/posegraph_bench.py [--sizes 1000 5000 20000] [--no-isam2]
        [--no-kitti] [--repeat 3]

The `kartvo odometry --offline` pipeline (VO, loops, pose graph, global BA) is measured by
bench/offline_bench.py.

Prints wall and CPU seconds (the machine may be shared: CPU time is this process's; median and
range over --repeat solves, optimise() and the bare LM alternating in one run), the iterations
and the ATE before/after. Target (issue 11): <= 1 s for 5 000 poses.

Measured 2026-12-18 (after the speed work), CPU seconds, median (range) of 5 solves,
optimise() / GTSAM's bare LM (COLAMD, its default lambda schedule) on the same factor graph,
alternating in one run. Load 3.6 (wall ~= CPU): laps 1000 (101+10 loops) 0.13 (0.11-0.23) /
0.08; laps 5000 (901+90) 0.97 (0.91-1.15) / 0.93 (0.90-0.96), ratio 1.05 (1.01-1.20), 10
iterations over both passes against the bare LM's 9 for one: at the 1 s target, not below it
with margin; KITTI 00 4541 (149+15) 0.49 (0.47-0.56) / 0.45, ratio 1.10. Load 9: laps 5000
0.91 (0.87-0.96) / 0.87. laps 20000 (3901+390), one solve, load ~6: 23.8 / 25.7 (13 vs 10
iterations). Every wrong loop down-weighted; true loops down-weighted 0, 1, 21, 0. Where the
5 000-pose figure came from (1.31-1.40 s quiet before): Gauss-Newton steps with an LM fallback
(no damped system: GN 0.74 vs LM 0.90 s for the same 9 iterations), METIS ordering on this
loop-dense graph (MapConfig.lm_ordering "auto"; elimination 0.065 vs 0.078 s), the rejection
pass's first solve stopping once the set of gated loops settles (7 instead of 9 iterations;
the second solve converges anyway), residuals from the factors' own errors, building without
per-edge conversions, poses read by extractPose3.

Third session (2026-12-18), laps 5000, what was tried for fewer or cheaper iterations:
- Instruction counts (callgrind, deterministic; the machine stayed at load 5-15, where CPU
  seconds move by +-30 % between solves): one optimise() 7.60e9 instructions, 7.52e9 (-1 %)
  with the ordering computed once per solve and passed with setOrdering (tried in d957ea8,
  reverted: GTSAM's optimisers already compute it once per optimiser, and the second pass was
  already ordered for its own graph, so it saved nothing real). ~28 % of the instructions are
  Eigen's dense kernels in the elimination, ~20 % memset/malloc/free inside GTSAM's
  elimination: the per-iteration cost is GTSAM's. Iterations unchanged: 7 + 3 = 10.
- Per iteration (load ~1.4): linearise 0.010 s, METIS 0.020 s (once per optimiser), elimination
  0.065 s with the 90 wrong loops (0.039 s without: they join far parts of the graph), back
  substitution 0.008, error 0.005.
- Rotation initialisation by chordal relaxation (gtsam.InitializePose3) before LM: with the
  wrong loops in the graph it is ruined (median rotation error 89 deg, the first pass then
  needs 20 iterations); with the true loops only (an oracle) it saves 2 of the first pass's 7
  iterations but costs 0.18 s itself: no gain. A robust chordal start would need an outlier
  test on rotations alone, which the identity-rotation wrong loops between parallel stretches
  pass.
- Iterative linear solvers (GaussNewtonParams ITERATIVE): subgraph preconditioner 21.8 s and
  block-Jacobi PCG 5.8 s for 7 iterations against 0.67 s direct, and a worse error.
- METIS vs COLAMD vs natural: natural ordering 66 s per elimination (fill).
So the 5 000-pose solve stays at GTSAM's floor: ~1.0 s CPU on the quiet machine (this session:
1.44 s, 1.22-1.64, over 5 solves at load 7, bare LM 1.28, ratio 1.12, 0.94-1.20).

Fourth session, 14:24 UTC, the QUIET machine (load 0.55 -> 0.62 over the run), laps 5000 (901+90
loops), 5 solves alternating: optimise() 0.86 s wall = CPU (0.85-0.95), 10 iterations; bare LM
0.82 s (0.80-0.83), 9 iterations; ratio 1.05 (1.02-1.16); ATE 5.84 -> 0.10 m; 90/90 wrong loops
down-weighted, 1 true. Target <= 1 s: met on the unshared machine (the third session's 1.00 s
was at load 1.3-1.8).

Fifth session, 18:09 UTC (load 1.0), laps 5000, 5 solves: optimise() 0.87 s (0.83-1.04), bare
LM 0.83 s (0.82-0.88), ratio 1.06 (0.97-1.22), 10 iterations, ATE 5.84 -> 0.10 m, 90/90 wrong
loops down-weighted. The busy-host run of the fourth session (15:55 UTC, other sessions on the
host): 1.04 s (0.92-1.19).

Before (same day, load 15-37): laps 1000 0.40 / 0.09; laps 5000 2.68 / 1.18; laps 20000
(3901+390) 31.0 / 24.9 (not rerun after the change); KITTI 00 0.82 / 0.41. ISAM2 fed vertex by
vertex, 1000 poses: 4.35 s CPU (1224 updates).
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
from mapping.posegraph import _values, build_factor_graph, optimise  # noqa: E402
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


def bare_lm(graph, init, cfg: MapConfig) -> tuple[object, int]:
    """GTSAM's own LM with its default parameters (COLAMD, lambda schedule) and the same stop
    rules: the reference the wrapper is measured against."""
    import gtsam

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.lm_max_iterations)
    params.setRelativeErrorTol(cfg.lm_relative_error_tol)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, init, params)
    return opt.optimize(), int(opt.iterations())


def bench_one(name: str, truth: np.ndarray, isam2: bool, repeat: int = 1) -> list[str]:
    cfg = MapConfig()
    d = drift_graph(truth, seed=1, wrong_fraction=0.1)
    g = d.graph
    walls, cpus, walls_b, cpus_b = [], [], [], []
    for _ in range(repeat):
        # alternate the two in one run so both see the same machine load
        c0, t0 = time.process_time(), time.perf_counter()
        res = optimise(g, cfg)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        graph = build_factor_graph(g, "cauchy", cfg.cauchy_k(6))
        init = _values(g)
        c1, t1 = time.process_time(), time.perf_counter()
        _, it_bare = bare_lm(graph, init, cfg)
        walls_b.append(time.perf_counter() - t1)
        cpus_b.append(time.process_time() - c1)
    a0 = ate(truth, g.poses, "se3").rmse
    a1 = ate(truth, res.poses, "se3").rmse
    lr = res.loops
    nt = d.n_true_loops
    ratio = np.array(cpus) / np.maximum(cpus_b, 1e-9)

    def spread(v: list[float]) -> str:
        if len(v) == 1:
            return f"{v[0]:.2f}"
        return f"{np.median(v):.2f} ({min(v):.2f}-{max(v):.2f})"

    rows = [f"| {name} | {len(truth)} | {nt}+{g.n_loops - nt} | {spread(walls)} | "
            f"{spread(cpus)} | {res.iterations} | {spread(walls_b)} | {spread(cpus_b)} | "
            f"{it_bare} | {spread(list(ratio))} | {a0:.2f} -> {a1:.2f} | "
            f"{int(lr.downweighted[nt:].sum())}/{g.n_loops - nt}, "
            f"{int(lr.downweighted[:nt].sum())} true |"]
    if isam2:
        c2, t2 = time.process_time(), time.perf_counter()
        ri = optimise(g, cfg, method="isam2")
        rows.append(f"| {name} ISAM2 | {len(truth)} | | {time.perf_counter() - t2:.2f} | "
                    f"{time.process_time() - c2:.2f} | {ri.iterations} updates | | | | | "
                    f"{a0:.2f} -> {ate(truth, ri.poses, 'se3').rmse:.2f} | "
                    f"{int(ri.loops.downweighted[nt:].sum())}/{g.n_loops - nt} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 20000])
    ap.add_argument("--no-isam2", action="store_true")
    ap.add_argument("--no-kitti", action="store_true")
    ap.add_argument("--repeat", type=int, default=3,
                    help="solves per graph up to 5 000 poses (median and range reported)")
    args = ap.parse_args()
    print("| graph | poses | loops (true+wrong) | wall s | CPU s | iterations | bare LM wall "
          "s | bare LM CPU s | bare LM iterations | CPU ratio optimise/bare | ATE m | wrong "
          "down-weighted |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        for row in bench_one(f"laps {n}", laps_trajectory(n), not args.no_isam2 and n <= 1000,
                             args.repeat if n <= 5000 else 1):
            print(row, flush=True)
    if not args.no_kitti:
        from tests.conftest import data_root
        from vo.trajectory import Trajectory

        f = data_root() / "gt_trajectories_only" / "kitti_00_poses.txt"
        if f.exists():
            for row in bench_one("KITTI 00", Trajectory.from_kitti(f).poses, False,
                                 args.repeat):
                print(row, flush=True)


if __name__ == "__main__":
    main()

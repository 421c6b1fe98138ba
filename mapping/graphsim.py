"""Pose graphs made from a ground-truth trajectory with seeded drift, true loops at revisits and
deliberately wrong loops — the test and benchmark input for :mod:`mapping.posegraph`.

Drift: every relative motion is perturbed on the right by a rotation with N(0, sigma_rot) per
axis and a translation with N(0, sigma_trans) per axis, and the initial values are the chained
perturbed motions. True loops: for every ``loop_every``-th frame, the nearest earlier frame at least
``min_gap`` frames back, if within ``radius``; the loop measures the true relative pose perturbed
like one odometry step. Wrong loops: random frame pairs more than ``wrong_min_dist`` apart whose
measurement claims they are at the same place (identity rotation, translation N(0, 1 m)) — what a
perceptual-aliasing false positive of place recognition looks like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapping.config import MapConfig
from mapping.posegraph import PoseGraph, chain_graph, information


@dataclass(frozen=True)
class DriftGraph:
    graph: PoseGraph
    truth: np.ndarray        # (N, 4, 4) ground-truth poses
    n_true_loops: int        # loop edges [0, n_true) are true, the rest are wrong


def _rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(v).as_matrix()


def _perturb(rng: np.random.Generator, n: int, sigma_rot: float, sigma_trans: float,
             ) -> np.ndarray:
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = _rotvec_to_matrix(rng.normal(0, sigma_rot, (n, 3)))
    D[:, :3, 3] = rng.normal(0, sigma_trans, (n, 3))
    return D


def true_revisits(positions: np.ndarray, every: int = 5, radius: float = 2.0,
                  min_gap: int = 100) -> np.ndarray:
    """(K, 2) pairs (earlier, later): each ``every``-th frame and its nearest earlier frame at
    least ``min_gap`` frames back, where that is within ``radius``."""
    from scipy.spatial import cKDTree

    out = []
    tree = cKDTree(positions)
    for i in range(min_gap + 1, len(positions), every):
        cand = [j for j in tree.query_ball_point(positions[i], radius) if j <= i - min_gap]
        if cand:
            c = np.asarray(cand)
            out.append((int(c[np.argmin(np.linalg.norm(positions[c] - positions[i], axis=1))]),
                        i))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def drift_graph(truth: np.ndarray, seed: int, wrong_fraction: float = 0.0,
                sigma_rot_deg: float = 0.15, sigma_trans: float = 0.02, loop_every: int = 5,
                radius: float = 2.0, min_gap: int = 100, wrong_min_dist: float = 20.0,
                cfg: MapConfig | None = None) -> DriftGraph:
    truth = np.asarray(truth, dtype=np.float64)
    rng = np.random.default_rng(seed)
    n = len(truth)
    Rt = np.swapaxes(truth[:-1, :3, :3], 1, 2)
    rel = np.tile(np.eye(4), (n - 1, 1, 1))
    rel[:, :3, :3] = Rt @ truth[1:, :3, :3]
    rel[:, :3, 3] = np.einsum("nij,nj->ni", Rt, truth[1:, :3, 3] - truth[:-1, :3, 3])
    sr = np.deg2rad(sigma_rot_deg)
    noisy_rel = rel @ _perturb(rng, n - 1, sr, sigma_trans)
    poses = np.empty_like(truth)
    poses[0] = truth[0]
    for k in range(n - 1):
        poses[k + 1] = poses[k] @ noisy_rel[k]
    P = truth[:, :3, 3]
    loops = true_revisits(P, loop_every, radius, min_gap)
    a, b = loops[:, 0], loops[:, 1]
    Ra = np.swapaxes(truth[a, :3, :3], 1, 2)
    lT = np.tile(np.eye(4), (len(loops), 1, 1))
    lT[:, :3, :3] = Ra @ truth[b, :3, :3]
    lT[:, :3, 3] = np.einsum("nij,nj->ni", Ra, P[b] - P[a])
    lT = lT @ _perturb(rng, len(loops), sr, sigma_trans)
    n_wrong = int(round(wrong_fraction * len(loops)))
    wrong: list[tuple[int, int]] = []
    while len(wrong) < n_wrong:
        i, j = sorted(int(x) for x in rng.integers(0, n, 2))
        if j - i > min_gap and np.linalg.norm(P[i] - P[j]) > wrong_min_dist:
            wrong.append((i, j))
    wT = np.tile(np.eye(4), (n_wrong, 1, 1))
    wT[:, :3, 3] = rng.normal(0, 1.0, (n_wrong, 3))
    odom_info = information(sr, sigma_trans, None)
    wrong_pairs = np.asarray(wrong, dtype=np.int64).reshape(-1, 2)
    g = chain_graph(poses, np.concatenate([loops, wrong_pairs]), np.concatenate([lT, wT]),
                    cfg=cfg, odom_info=odom_info, loop_info=odom_info)
    return DriftGraph(graph=g, truth=truth, n_true_loops=len(loops))

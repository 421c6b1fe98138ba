"""Closing the loops of one VO run: the keyframes of a :class:`vo.vomap.MapSnapshot` and the
verified loops (:mod:`mapping.loops`) as a pose graph, optimised, and every frame's pose
re-attached to its optimised keyframe.

Monocular runs get a Sim(3) graph (each keyframe also carries a scale: the VO's scale drifts);
runs with a metric scale (camera height) an SE(3) one. Odometry edges join consecutive keyframes
and each keyframe to its covisible ones (the VO's own relative poses, as in ORB-SLAM's essential
graph); their translation sigma is relative to the length of the edge, because a monocular
map has no unit. Loop edges carry the robust kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mapping import MapError
from mapping.config import MapConfig
from mapping.loops import LoopClosure
from mapping.posegraph import PoseGraph, PoseGraphResult, information, optimise, relative
from vo.evaluate import apply_similarity, umeyama


@dataclass(frozen=True)
class ClosedRun:
    graph: PoseGraph
    result: PoseGraphResult
    kf_ids: np.ndarray            # keyframe id of each graph vertex
    poses: np.ndarray             # (N, 4, 4) every trajectory row, loop-closed
    loop_pairs: np.ndarray        # (K, 2) trajectory rows (a, b) of the loop edges
    loops: tuple[LoopClosure, ...] = ()   # the loops, in graph loop-edge order


def keyframe_graph(snapshot, loops: tuple[LoopClosure, ...], cfg: MapConfig,
                   sim3: bool = True) -> PoseGraph:
    kfs = snapshot.keyframes
    ids = np.array([kf.id for kf in kfs], dtype=np.int64)
    pos = {int(k): n for n, k in enumerate(ids)}
    poses = np.array([kf.T_wc for kf in kfs], dtype=np.float64)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    unit = float(np.median(steps)) if len(steps) else 1.0
    unit = unit if unit > 0 else 1.0
    sr = np.deg2rad(cfg.vo_sigma_rot_deg)
    ls = cfg.odom_sigma_log_scale if sim3 else None
    pairs: set[tuple[int, int]] = set()
    for n in range(len(kfs) - 1):
        pairs.add((n, n + 1))
    for n, kf in enumerate(kfs):
        for c in kf.covisible[: cfg.covisible_edges]:
            m = pos.get(int(c))
            if m is not None and m != n:
                pairs.add((min(n, m), max(n, m)))
    ei, ej, eT, es, einfo, eloop = [], [], [], [], [], []
    for a, b in sorted(pairs):
        T, _ = relative(poses[a], poses[b])
        length = max(float(np.linalg.norm(T[:3, 3])), 0.1 * unit)
        ei.append(a)
        ej.append(b)
        eT.append(T)
        es.append(1.0)
        einfo.append(information(sr, cfg.vo_sigma_trans_rel * length, ls))
        eloop.append(False)
    loop_info = information(np.deg2rad(cfg.loop_sigma_rot_deg), cfg.loop_sigma_trans_rel * unit,
                            cfg.loop_sigma_log_scale if sim3 else None)
    for lc in loops:
        ei.append(pos[lc.a])
        ej.append(pos[lc.b])
        eT.append(lc.T)
        es.append(lc.s if sim3 else 1.0)
        einfo.append(loop_info)
        eloop.append(True)
    d = 7 if sim3 else 6
    return PoseGraph(ids=ids, poses=poses, scales=np.ones(len(ids)),
                     edge_i=np.asarray(ei, dtype=np.int64), edge_j=np.asarray(ej, dtype=np.int64),
                     edge_T=np.asarray(eT).reshape(-1, 4, 4), edge_s=np.asarray(es),
                     edge_info=np.asarray(einfo).reshape(-1, d, d),
                     edge_loop=np.asarray(eloop, dtype=bool), sim3=sim3)


def attach_frames(snapshot, kf_ids: np.ndarray, kf_poses: np.ndarray, kf_scales: np.ndarray,
                  ) -> np.ndarray:
    """Every trajectory row's camera-to-world pose from its (optimised) keyframe: the row sits
    at ``inv(frame_T_rel)`` in the keyframe's camera frame, in the keyframe's own units."""
    pos = {int(k): n for n, k in enumerate(kf_ids)}
    rows = len(snapshot.frame_kf)
    out = np.zeros((rows, 4, 4))
    for r in range(rows):
        n = pos[int(snapshot.frame_kf[r])]
        rel = np.linalg.inv(snapshot.frame_T_rel[r])      # row camera -> keyframe camera
        R, t, s = kf_poses[n, :3, :3], kf_poses[n, :3, 3], kf_scales[n]
        out[r] = np.eye(4)
        out[r, :3, :3] = R @ rel[:3, :3]
        out[r, :3, 3] = s * R @ rel[:3, 3] + t
    return out


def anchored(g: PoseGraph, idx: np.ndarray, xyz: np.ndarray, sigma: np.ndarray) -> PoseGraph:
    """``g`` moved into the frame of known world positions ``xyz`` of its vertices ``idx`` (a
    geo-tagged map's, with standard deviations ``sigma``, m) and given them as position priors.
    The move is the similarity (rigid for an SE(3) graph, whose scale is metric already) that
    fits the vertices' positions onto ``xyz``, so the optimiser starts near the priors rather
    than in the VO's own frame; the relative measurements are unchanged by it."""
    idx = np.asarray(idx, dtype=np.int64)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(idx) < 3:
        raise MapError(f"anchoring a pose graph needs 3 or more positions, got {len(idx)}")
    R, t, s = umeyama(g.poses[idx, :3, 3], xyz, with_scale=g.sim3)
    return replace(g, poses=apply_similarity(g.poses, R, t, s), scales=g.scales * s,
                   prior_i=idx, prior_xyz=xyz, prior_sigma=np.asarray(sigma, dtype=np.float64))


def close_loops(snapshot, loops: tuple[LoopClosure, ...], cfg: MapConfig | None = None,
                sim3: bool | None = None, method: str = "lm",
                positions: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                ) -> ClosedRun:
    """Optimise the keyframe graph with ``loops`` and re-attach every frame. ``sim3`` defaults
    to True unless the snapshot has a metric scale (``snapshot.scale != 1``). ``positions``
    (keyframe index, world xyz, sigma m: a geo-tagged map's fixes) anchors the graph in their
    frame (:func:`anchored`); the poses returned are then in it."""
    cfg = cfg or MapConfig()
    if sim3 is None:
        sim3 = float(getattr(snapshot, "scale", 1.0)) == 1.0
    g = keyframe_graph(snapshot, loops, cfg, sim3=sim3)
    if positions is not None:
        g = anchored(g, *positions)
    res = optimise(g, cfg, method=method)
    poses = attach_frames(snapshot, g.ids, res.poses, res.scales)
    row_of = {kf.id: kf.frame for kf in snapshot.keyframes}
    pairs = np.array([(row_of[lc.a], row_of[lc.b]) for lc in loops], dtype=np.int64
                     ).reshape(-1, 2)
    return ClosedRun(graph=g, result=res, kf_ids=g.ids, poses=poses, loop_pairs=pairs,
                     loops=tuple(loops))

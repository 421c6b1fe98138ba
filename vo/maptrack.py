"""Tracking against the local map's points (descriptor modes): 3D-2D matches found by
projecting the window's map points into the frame.

:func:`search_by_projection` adds matches after a successful PnP against the keyframe's points
and refines the pose on all of them; :func:`track_motion_model` finds the pose when that PnP
failed, from the points projected with the constant-velocity prediction. Both record the new
matches in the observation (``extra_cur`` / ``extra_pid``): a new keyframe made from the frame
inherits them.
"""

from __future__ import annotations

import numpy as np

from vo.config import VOConfig
from vo.guided import match_by_projection
from vo.pose import refine_pose, solve_pnp
from vo.vomap import Keyframe, MapPoints, Observation

__all__ = ["search_by_projection", "track_motion_model", "window_points"]


def window_points(points: MapPoints, window: list[Keyframe]) -> np.ndarray:
    """Ids of the valid map points seen by the keyframes of ``window`` (sorted, unique)."""
    cand = np.unique(np.concatenate([kf.pids for kf in window]))
    return cand[points.valid(cand)]


def search_by_projection(T: np.ndarray, ob: Observation, pids_in: np.ndarray,
                         corr_in: np.ndarray, points: MapPoints, kf: Keyframe,
                         window: list[Keyframe], K: np.ndarray, size: tuple[int, int],
                         cfg: VOConfig) -> tuple[np.ndarray, int]:
    """More 3D-2D matches: project the map points of ``window`` with the PnP pose ``T`` and
    match them to this frame's unmatched features within ``search_radius_px``; refine the pose.

    ``pids_in`` / ``corr_in``: the PnP inliers' map points and their correspondence indices in
    ``ob`` (the correspondences to keyframe ``kf``). Sets ``ob.extra_cur`` / ``ob.extra_pid``.
    Returns the refined pose and the number of inlier map points (``T`` and
    ``len(pids_in)`` if nothing was added).
    """
    cand = window_points(points, window)
    cand = np.setdiff1d(cand, pids_in)
    free = np.ones(len(ob.feats_u), dtype=bool)
    if cfg.fuse:
        # features matched to the keyframe without a map point may be an older point
        # whose track broke (found here: linked instead of triangulated again)
        free[ob.cur_idx[points.valid(kf.pids[ob.kf_i])]] = False
    else:
        free[ob.cur_idx] = False
    fidx = np.flatnonzero(free)
    if len(cand) == 0 or len(fidx) == 0 or points.desc is None:
        return T, len(pids_in)
    f, c = match_by_projection(T, points.xyz[cand], points.desc[cand],
                               ob.feats_u[fidx], ob.feats.descriptors[fidx], K,
                               size, cfg.search_radius_px, ob.max_dist)
    if len(f) == 0:
        return T, len(pids_in)
    cur, pid = fidx[f], cand[c]
    X = np.vstack((points.xyz[pids_in], points.xyz[pid]))
    uv_all = np.vstack((ob.p_cur[corr_in], ob.feats_u[cur]))
    T2, inl = refine_pose(T, X, uv_all, K, cfg.pnp_threshold_px)
    if inl.sum() < len(pids_in) * 0.8:                # refinement made things worse
        return T, len(pids_in)
    extra_inl = inl[len(pids_in):]
    ob.extra_cur, ob.extra_pid = cur[extra_inl], pid[extra_inl]
    return T2, int(inl.sum())


def track_motion_model(pred: np.ndarray, ob: Observation, points: MapPoints,
                       window: list[Keyframe], K: np.ndarray, size: tuple[int, int],
                       cfg: VOConfig) -> tuple[np.ndarray, int] | None:
    """Pose from the map points of ``window`` projected with the predicted pose ``pred`` and
    matched to this frame's features (within 3x ``search_radius_px``), then PnP.

    Sets ``ob.extra_cur`` / ``ob.extra_pid`` to the inlier matches. Returns the pose and the
    number of inliers; ``None`` without a descriptor map or frame features, with
    ``search_radius_px`` 0, or too few inliers.
    """
    if points.desc is None or ob.feats is None or cfg.search_radius_px <= 0:
        return None
    cand = window_points(points, window)
    f, c = match_by_projection(pred, points.xyz[cand], points.desc[cand], ob.feats_u,
                               ob.feats.descriptors, K, size,
                               3 * cfg.search_radius_px, ob.max_dist)
    if len(f) < cfg.min_pnp_points:
        return None
    pnp = solve_pnp(points.xyz[cand[c]], ob.feats_u[f], K,
                    threshold=cfg.pnp_threshold_px, iterations=cfg.pnp_iterations,
                    min_inliers=cfg.min_pnp_points)
    if not pnp.ok:
        return None
    ob.extra_cur, ob.extra_pid = f[pnp.inliers], cand[c][pnp.inliers]
    return pnp.T_cw, pnp.n_inliers

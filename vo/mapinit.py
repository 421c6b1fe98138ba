"""Start-up of the VO's map: two-view geometry to the first keyframe and the first map points.

Until the parallax from the first keyframe suffices for an essential matrix, frames get the
rotation only and wait (the orchestrator, :class:`vo.odometry.MonocularVO`, keeps them and
starts again from a new first keyframe when the old one leaves the view); once two views
triangulate at least ``max(min_pnp_points, 40)`` points (:func:`first_points`), those points
(median depth ``init_depth`` map units, or after a map restart the distance the kart covered at
its speed before the loss, :func:`restart_baseline`) start the map, and the waiting frames are
tracked against them by PnP (:func:`resolve_pending`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vo.config import VOConfig
from vo.pose import RelativePose, inv_T, make_T, relative_pose, solve_pnp, triangulate
from vo.vomap import FrameRecord, Keyframe, MapPoints

__all__ = ["FirstPoints", "first_points", "resolve_pending", "restart_baseline", "start_pose"]


@dataclass(frozen=True)
class FirstPoints:
    """The map's first points: world positions and the frame's pose in the map's scale."""

    T: np.ndarray        # T_cw of the frame
    Xw: np.ndarray       # M×3 world points
    sel: np.ndarray      # M correspondence indices (into the observation's kf_i) they come from


def restart_baseline(speed: tuple[float, bool] | None, t_frame: float, t_kf: float,
                     frame: int, kf_frame: int) -> float | None:
    """After a map restart: the distance between frames ``kf_frame`` and ``frame`` (times
    ``t_kf``, ``t_frame``) at ``speed`` = (speed, in time?) before the loss (``None`` if
    there was no restart or no speed)."""
    if speed is None:
        return None
    v, in_time = speed
    dt = t_frame - t_kf if in_time else float(frame - kf_frame)
    return v * dt if np.isfinite(dt) and v * dt > 0 else None


def start_pose(p_kf: np.ndarray, p_cur: np.ndarray, fading: bool, K: np.ndarray,
               cfg: VOConfig, par_px: float, fading_par_px: float) -> RelativePose:
    """The relative pose of the frame to the first keyframe (pixels ``p_kf`` / ``p_cur``):
    "ok" from ``par_px`` of parallax on, or from ``fading_par_px`` when the keyframe is
    leaving the view (``fading``)."""
    rel = relative_pose(p_kf, p_cur, K, cfg.essential_method, cfg.essential_threshold_px,
                        cfg.essential_prob, cfg.min_inliers, par_px)
    if rel.kind == "rotation" and fading and rel.parallax_px >= fading_par_px:
        # the first keyframe is leaving the view with some parallax: start the map with
        # it (if it triangulates) rather than restart and lose the motion so far
        retry = relative_pose(p_kf, p_cur, K, cfg.essential_method,
                              cfg.essential_threshold_px, cfg.essential_prob,
                              cfg.min_inliers, fading_par_px)
        if retry.kind == "ok":
            rel = retry
    return rel


def first_points(rel: RelativePose, p_kf: np.ndarray, p_cur: np.ndarray, T_kf: np.ndarray,
                 K: np.ndarray, cfg: VOConfig, init_depth: float,
                 baseline: float | None) -> FirstPoints | None:
    """The inliers of ``rel`` (an "ok" relative pose to the keyframe at ``T_kf``)
    triangulated, scaled to median depth ``init_depth`` or (a restarted map) to the keyframe-
    to-frame ``baseline``; ``None`` with fewer than ``max(min_pnp_points, 40)`` points."""
    inl = rel.inliers
    # triangulate in the keyframe's frame with a unit baseline, then fix the scale:
    # median depth init_depth (10 units, or after a restart the depth the old map had)
    T_rel = make_T(rel.R, rel.t)
    X, ok = triangulate(np.eye(4), T_rel, p_kf[inl], p_cur[inl], K,
                        cfg.tri_max_reproj_px, cfg.tri_min_angle_deg)
    if ok.sum() < max(cfg.min_pnp_points, 40):
        return None
    s = init_depth / max(float(np.median(X[ok, 2])), 1e-9)
    if baseline is not None:
        # a restarted map: its baseline is the distance the kart covered at the speed it
        # had before the loss (the old map's depth would give the new scene's depth, 3x off
        # where a near hedge replaced a far view)
        s = baseline
    T_rel[:3, 3] *= s
    T = T_rel @ T_kf
    Tw = inv_T(T_kf)
    Xw = (X[ok] * s) @ Tw[:3, :3].T + Tw[:3, 3]
    return FirstPoints(T, Xw, np.flatnonzero(inl)[ok])


def resolve_pending(pending: list[tuple[int, np.ndarray, np.ndarray]],
                    records: list[FrameRecord], kfs: dict[int, Keyframe], points: MapPoints,
                    K: np.ndarray, cfg: VOConfig) -> None:
    """Frames seen before the map existed: PnP against the first keyframe's points (their
    records are updated in place; ``pending`` is emptied)."""
    for frame, kf_i, p_cur in pending:
        rec = records[frame]
        kf = kfs[rec.kf_id]
        pids = kf.pids[kf_i]
        has = points.valid(pids)
        if has.sum() < cfg.min_pnp_points:
            continue
        pnp = solve_pnp(points.xyz[pids[has]], p_cur[has], K, threshold=cfg.pnp_threshold_px,
                        min_inliers=cfg.min_pnp_points)
        if pnp.ok:
            rec.T_rel = pnp.T_cw @ inv_T(kf.T_cw)
            rec.status = "tracked"
    pending.clear()

"""Start-up of the VO's map: the first keyframe's correspondences, two-view geometry, and the
first map points.

Until the parallax from the first keyframe suffices for an essential matrix, frames get the
rotation only and wait (``pending``); once two views triangulate at least
``max(min_pnp_points, 40)`` points, those points (median depth ``init_depth`` map units, or
after a map restart the distance the kart covered at its speed before the loss) start the map,
and the waiting frames are tracked against them by PnP.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vo.config import VOConfig
from vo.pose import inv_T, make_T, relative_pose, solve_pnp, triangulate
from vo.vomap import FrameRecord, Keyframe, MapPoints, Observation

if TYPE_CHECKING:
    from vo.odometry import MonocularVO

__all__ = ["initialise", "resolve_pending", "restart_baseline"]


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


def initialise(vo: MonocularVO, frame: int, ts: float, ob: Observation,
               image: np.ndarray) -> FrameRecord:
    """One frame before the map exists: start the map from it if the two views allow."""
    cfg = vo.cfg
    kf = vo.kf
    nb, na = ob.n_before, ob.n_after
    p_kf = kf.xy[ob.kf_i]
    n_corr = len(ob.kf_i)
    fading = (n_corr < 3 * cfg.min_inliers or vo.frontend.first_keyframe_fading(n_corr))
    rel = relative_pose(p_kf, ob.p_cur, vo.K, cfg.essential_method,
                        cfg.essential_threshold_px, cfg.essential_prob, cfg.min_inliers,
                        vo._init_par_px)
    if rel.kind == "rotation" and fading and rel.parallax_px >= vo._init_fading_px:
        # the first keyframe is leaving the view with some parallax: start the map with
        # it (if it triangulates) rather than restart and lose the motion so far
        retry = relative_pose(p_kf, ob.p_cur, vo.K, cfg.essential_method,
                              cfg.essential_threshold_px, cfg.essential_prob,
                              cfg.min_inliers, vo._init_fading_px)
        if retry.kind == "ok":
            rel = retry
    if rel.kind == "failed":
        return vo._filled(ts, nb, na, ob, image)
    if rel.kind == "ok":
        inl = rel.inliers
        # triangulate in the keyframe's frame with a unit baseline, then fix the scale:
        # median depth 10 units (or, after a reset, the depth the old map had)
        T_rel = make_T(rel.R, rel.t)
        X, ok = triangulate(np.eye(4), T_rel, p_kf[inl], ob.p_cur[inl], vo.K,
                            cfg.tri_max_reproj_px, cfg.tri_min_angle_deg)
        if ok.sum() >= max(cfg.min_pnp_points, 40):
            s = vo._init_depth / max(float(np.median(X[ok, 2])), 1e-9)
            base = restart_baseline(vo._restart_speed, vo._frame_time(frame),
                                    vo._frame_time(kf.frame), frame, kf.frame)
            if base is not None:
                # a restarted map: its baseline is the distance the kart covered at the
                # speed it had before the loss (the old map's depth would give the new
                # scene's depth, 3x off where a near hedge replaced a far view)
                s = base
            vo._restart_speed = None
            T_rel[:3, 3] *= s
            T = T_rel @ kf.T_cw
            Tw = inv_T(kf.T_cw)
            Xw = (X[ok] * s) @ Tw[:3, :3].T + Tw[:3, 3]
            sel = np.flatnonzero(inl)[ok]
            ids = vo.map.add(Xw, None if kf.desc is None else kf.desc[ob.kf_i[sel]])
            kf.pids[ob.kf_i[sel]] = ids
            vo.initialised = True
            last = vo.motion.last_frame
            if last is None or last < kf.frame:
                vo._remember(kf.frame, kf.T_cw)     # a velocity for the prediction
            vo._remember(frame, T)
            new = vo._new_keyframe(frame, T, ob, image, np.flatnonzero(inl), kf)
            if new is not None:
                resolve_pending(vo._pending, vo.records, vo.kfs, vo.map, vo.K, cfg)
                return FrameRecord(new.id, np.eye(4), ts, "keyframe", int(ok.sum()), nb, na)
    # rotation only (or not yet enough parallax): keep the rotation, invent no translation
    T = make_T(rel.R, np.zeros(3)) @ kf.T_cw
    vo._remember(frame, T)
    status = "rotation" if rel.kind == "rotation" else "init"
    if fading:
        # the first keyframe is leaving the view: start again from this frame
        vo._pending.clear()
        new = vo._new_keyframe(frame, T, ob, image, np.flatnonzero(rel.inliers), None)
        if new is not None:
            return FrameRecord(new.id, np.eye(4), ts, status, rel.n_inliers, nb, na)
    vo._pending.append((frame, ob.kf_i.copy(), ob.p_cur.copy()))
    vo.frontend.keep(ob)
    return FrameRecord(kf.id, T @ inv_T(kf.T_cw), ts, status, rel.n_inliers, nb, na)

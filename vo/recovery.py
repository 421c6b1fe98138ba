"""Recovery of a frame whose PnP failed: the relative pose to the keyframe from the essential
matrix, its translation scaled by the map (or the predicted motion), refined on the map points
that are still seen.

:func:`recover` only computes; the orchestrator (:class:`vo.odometry.MonocularVO`) acts on the
:class:`Recovered` pose: it keeps the keyframe (a rotation with the keyframe well in view) or
makes the frame a keyframe, and fills the frame when nothing was recovered.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from vo.config import VOConfig
from vo.pose import RelativePose, inv_T, make_T, refine_pose_two_view, relative_pose, triangulate
from vo.vomap import Keyframe, MapPoints, Observation

__all__ = ["Recovered", "baseline_from_structure", "recover", "refine_recovered"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Recovered:
    T: np.ndarray            # T_cw of the frame
    inliers: np.ndarray      # bool per correspondence: the relative pose's inliers
    n_inliers: int
    kind: str                # the relative pose's kind: "ok" or "rotation"
    keep_keyframe: bool      # rotation only, keyframe well in view: no new keyframe


def recover(ob: Observation, kf: Keyframe, pred: np.ndarray, points: MapPoints,
            K: np.ndarray, cfg: VOConfig, frame: int) -> Recovered | None:
    """PnP failed on the correspondences ``ob`` to keyframe ``kf``: the relative pose to the
    keyframe, scaled by the map (``recover_scale_from_map``) or by the distance to the
    predicted pose ``pred``; ``None`` if no relative pose is found. ``frame``: for the log."""
    rel = relative_pose(kf.xy[ob.kf_i], ob.p_cur, K, cfg.essential_method,
                        cfg.essential_threshold_px, cfg.essential_prob, cfg.min_inliers, 2.0)
    if rel.kind == "failed":
        return None
    if rel.kind == "rotation":
        # too little parallax for a direction: the rotation, and the predicted translation
        # (a zero step here would make the motion model, and with it the scale, collapse)
        T = make_T(rel.R, (pred @ inv_T(kf.T_cw))[:3, 3]) @ kf.T_cw
        if len(ob.kf_i) >= 3 * cfg.min_inliers:
            T = refine_recovered(T, ob, rel.inliers, kf, points, K, cfg, frame)
            # the keyframe is still well in view: keep it (a keyframe from a pair without
            # parallax triangulates nothing and starves the map)
            return Recovered(T, rel.inliers, rel.n_inliers, rel.kind, True)
    else:
        dist = (baseline_from_structure(ob, rel, kf, points, K, cfg)
                if cfg.recover_scale_from_map else None)
        if dist is None:
            dist = np.linalg.norm(inv_T(pred)[:3, 3] - inv_T(kf.T_cw)[:3, 3])
        T = make_T(rel.R, rel.t * dist) @ kf.T_cw
    T = refine_recovered(T, ob, rel.inliers, kf, points, K, cfg, frame)
    return Recovered(T, rel.inliers, rel.n_inliers, rel.kind, False)


def refine_recovered(T: np.ndarray, ob: Observation, inliers: np.ndarray, kf: Keyframe,
                     points: MapPoints, K: np.ndarray, cfg: VOConfig,
                     frame: int) -> np.ndarray:
    """The recovered pose ``T`` refined on the keyframe's map points among the
    correspondences (too few for PnP) together with the epipolar terms of the relative-pose
    ``inliers`` (:func:`vo.pose.refine_pose_two_view`); ``T`` itself if too few agree or
    ``recover_min_points`` is 0."""
    if cfg.recover_min_points <= 0:
        return T
    pids = kf.pids[ob.kf_i]
    has = points.valid(pids)
    if has.sum() < cfg.recover_min_points:
        return T
    out = refine_pose_two_view(T, points.xyz[pids[has]], ob.p_cur[has], kf.T_cw,
                               kf.xy[ob.kf_i[inliers]], ob.p_cur[inliers], K,
                               cfg.pnp_threshold_px, cfg.recover_min_points)
    if out is None:
        return T
    log.debug("frame %d: recovered pose refined on %d map points", frame, int(out[1].sum()))
    return out[0]


def baseline_from_structure(ob: Observation, rel: RelativePose, kf: Keyframe,
                            points: MapPoints, K: np.ndarray, cfg: VOConfig) -> float | None:
    """Length of the keyframe-to-frame translation from the map: the essential-matrix
    inliers that have a map point, triangulated with a unit baseline, against their map
    depths in the keyframe (median ratio). Needs no timing, unlike the prediction.
    ``None`` with fewer than 8 such points."""
    pids = kf.pids[ob.kf_i]
    use = np.flatnonzero(rel.inliers & points.valid(pids))
    if len(use) < 8:
        return None
    X, ok = triangulate(np.eye(4), make_T(rel.R, rel.t), kf.xy[ob.kf_i[use]],
                        ob.p_cur[use], K, cfg.tri_max_reproj_px, cfg.tri_min_angle_deg)
    z_map = (points.xyz[pids[use]] @ kf.T_cw[2, :3] + kf.T_cw[2, 3])
    good = ok & (z_map > 0) & (X[:, 2] > 0)
    if good.sum() < 8:
        return None
    return float(np.median(z_map[good] / X[good, 2]))

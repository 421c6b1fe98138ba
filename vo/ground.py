"""Absolute scale from a known camera height: fit the ground plane under the camera.

Two sources of ground points, each fitted with a RANSAC plane whose normal is close to the
camera's y axis (down): the map points a keyframe sees below the horizon, and road-region
corners tracked from each frame into the next (:func:`track_ground`) and triangulated with the
two frames' final poses. The second is what a kart needs: its camera is 19 cm above a road
whose near texture flows too fast, and is too smooth for SIFT, to enter the map (measured on
rendered 30 frames/s kart runs: SIFT keyframes see 0-2 mapped road points). The camera's
distance to the plane, in map units, against the known height in metres gives the metric scale
there. Scales are smoothed over neighbouring estimates and applied to each frame's motion, so
the scale cannot drift.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from vo.pose import triangulate
from vo.trajectory import Trajectory

log = logging.getLogger(__name__)


def ground_height(Xc: np.ndarray, uv: np.ndarray, size: tuple[int, int], cx: float, cy: float,
                  max_tilt_deg: float = 25.0, min_points: int = 12, iterations: int = 200,
                  rel_tol: float = 0.04, roi: tuple[float, float] = (0.25, 0.35),
                  seed: int = 0) -> float | None:
    """Distance from the camera to the ground plane, in the units of ``Xc`` (camera frame).

    ``Xc`` N×3 points in the camera frame, ``uv`` their pixels, ``size`` (width, height).
    Candidates lie in the road region in front of the camera: below the horizon by more than
    ``roi[0]`` of the rows under it, within ``roi[1]`` of the image width from the centre, and
    below the camera (``y > 0``). ``None`` if no plane is supported by ``min_points`` points.
    """
    Xc = np.asarray(Xc, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    w, h = size
    cand = ((Xc[:, 1] > 0) & (Xc[:, 2] > 0) & (uv[:, 1] > cy + roi[0] * (h - cy))
            & (np.abs(uv[:, 0] - cx) < roi[1] * w))
    P = Xc[cand]
    if len(P) < min_points:
        return None
    cos_tilt = np.cos(np.deg2rad(max_tilt_deg))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(P), size=(iterations, 3))
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-12
    n[good] /= norm[good, None]
    n[n[:, 1] < 0] *= -1                                   # normal pointing down (+y)
    d = -np.einsum("ij,ij->i", n, a)                       # plane n·x + d = 0; height = -d
    good &= (n[:, 1] > cos_tilt) & (-d > 0)
    if not good.any():
        return None
    n, d = n[good], d[good]
    tol = rel_tol * (-d)                                    # tolerance relative to the height
    res = np.abs(P @ n.T + d)                               # N×H
    score = (res < tol).sum(axis=0)
    best = int(np.argmax(score))
    inl = res[:, best] < tol[best]
    if inl.sum() < min_points:
        return None
    # least-squares refit on the inliers
    Q = P[inl]
    mu = Q.mean(axis=0)
    _, _, Vt = np.linalg.svd(Q - mu)
    nn = Vt[2] if Vt[2, 1] > 0 else -Vt[2]
    if nn[1] < cos_tilt:
        return None
    h = float(nn @ mu)
    return h if h > 0 else None


def road_mask(shape: tuple[int, int], cx: float, cy: float,
              roi: tuple[float, float] = (0.25, 0.35)) -> np.ndarray:
    """uint8 mask (255 = road region) of :func:`ground_height`'s candidate region."""
    h, w = shape[:2]
    m = np.zeros((h, w), np.uint8)
    y0 = int(np.ceil(cy + roi[0] * (h - cy)))
    x0, x1 = int(np.floor(cx - roi[1] * w)), int(np.ceil(cx + roi[1] * w))
    m[max(y0, 0):, max(x0, 0):min(x1, w)] = 255
    return m


def track_ground(grey0: np.ndarray, grey1: np.ndarray, mask: np.ndarray, n: int = 150,
                 window: int = 21, levels: int = 4,
                 refine_window: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the road region (``mask``) of ``grey0`` tracked into ``grey1`` (raw pixels,
    N×2 each), kept where the backward track returns within 1 px.

    Asphalt is weakly textured: corners are accepted down to a low quality level, and the wide
    window and deep pyramid follow the fast flow of the road just in front of the camera.
    With ``refine_window`` (``VOConfig.ground_refine_window``, 0 = off) the wide window's
    track is then refined at full resolution in that small a window, and kept if it moves
    less than 3 px: LK fits one translation over its window, but the road's flow grows fast
    towards the bottom of the image, and a 21 px window's estimate is pulled away from the
    corner's own flow (the measurements are in the config's comment).
    """
    none = np.zeros((0, 2))
    pts = cv2.goodFeaturesToTrack(grey0, n, 0.001, 10, mask=mask, blockSize=7)
    if pts is None or len(pts) < 3:
        return none, none.copy()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(grey0, grey1, pts, None, winSize=(window, window),
                                          maxLevel=levels, criteria=crit)
    if p1 is None:
        return none, none.copy()
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(grey1, grey0, p1, None, winSize=(window, window),
                                           maxLevel=levels, criteria=crit)
    fb = np.linalg.norm((p0r - pts).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < 1.0)
    if refine_window:
        crit0 = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
        q1, st3, _ = cv2.calcOpticalFlowPyrLK(grey0, grey1, pts, p1.copy(), None,
                                              winSize=(refine_window, refine_window),
                                              maxLevel=0, criteria=crit0,
                                              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        ok &= (st3.ravel() == 1) & (np.linalg.norm((q1 - p1).reshape(-1, 2), axis=1) < 3.0)
        p1 = q1
    return pts.reshape(-1, 2)[ok].astype(np.float64), p1.reshape(-1, 2)[ok].astype(np.float64)


def pair_ground_height(T0_cw: np.ndarray, T1_cw: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                       camera, cfg) -> float | None:
    """Camera height above the ground (map units) at frame 0 from road points ``p0`` -> ``p1``
    (undistorted pixels) of two frames with poses ``T0_cw``, ``T1_cw``."""
    if len(p0) < cfg.ground_min_points:
        return None
    X, ok = triangulate(T0_cw, T1_cw, p0, p1, camera.K, 1.0, 0.3)
    if ok.sum() < cfg.ground_min_points:
        return None
    Xc = X[ok] @ T0_cw[:3, :3].T + T0_cw[:3, 3]
    return ground_height(Xc, p0[ok], camera.size, camera.cx, camera.cy,
                         cfg.ground_max_tilt_deg, cfg.ground_min_points)


def smooth_scales(kf_frames: np.ndarray, kf_scales: np.ndarray, n_frames: int,
                  sigma_kf: float = 50.0) -> np.ndarray:
    """Per-frame scale from noisy keyframe scales (NaN = unknown).

    Outliers (beyond 25 % of the median) are dropped; the rest are averaged in log space with
    Gaussian weights over the keyframe index (``sigma_kf`` keyframes), which follows slow drift
    without passing single-keyframe noise into the trajectory. Held between keyframes.
    """
    kf_frames = np.asarray(kf_frames)
    s = np.asarray(kf_scales, dtype=np.float64)
    ok = np.isfinite(s) & (s > 0)
    if not ok.any():
        return np.full(n_frames, np.nan)
    med = np.median(s[ok])
    ok &= np.abs(np.log(np.where(ok, s, 1.0) / med)) < np.log(1.25)
    k = np.arange(len(s))
    ls = np.log(np.where(ok, s, 1.0))
    sm = np.empty(len(s))
    for i in range(len(s)):
        w = np.exp(-0.5 * ((k - i) / sigma_kf) ** 2) * ok
        sm[i] = np.exp(np.sum(w * ls) / np.sum(w)) if w.sum() > 0 else med
    return np.interp(np.arange(n_frames), kf_frames, sm)


def apply_frame_scales(traj: Trajectory, scales: np.ndarray) -> Trajectory:
    """Re-integrate the trajectory with each frame's motion (from the previous frame) scaled."""
    P = traj.poses
    out = P.copy()
    if len(P) == 0:
        return traj
    out[0, :3, 3] = P[0, :3, 3] * scales[0]
    for i in range(1, len(P)):
        rel = np.linalg.inv(P[i - 1]) @ P[i]
        rel[:3, 3] *= 0.5 * (scales[i - 1] + scales[i])
        out[i] = out[i - 1] @ rel
    return Trajectory(traj.timestamps, out)


def metric_trajectory(traj: Trajectory, keyframes: list, mapping, camera, cfg,
                      stats=None, pairs: list | None = None) -> Trajectory:
    """``traj`` in metres from the ground plane under each keyframe (``cfg.camera_height``).

    ``keyframes``: ``vo.vomap.Keyframe`` list, ``mapping``: ``vo.vomap.MapPoints``; ``pairs``:
    road tracks ``(frame, p_frame, p_next)`` (undistorted pixels, frame -> frame + 1). Fills
    ``stats.ground_keyframes`` (keyframes and frame pairs with a plane) / ``stats.metric_scale``
    when given.
    """
    frames, scales = [], []
    for i, p0, p1 in pairs or ():
        if i + 1 >= len(traj):
            continue
        h = pair_ground_height(np.linalg.inv(traj.poses[i]), np.linalg.inv(traj.poses[i + 1]),
                               p0, p1, camera, cfg)
        if h is not None:
            frames.append(i)
            scales.append(cfg.camera_height / h)
    for kf in keyframes:
        ok = mapping.valid(kf.pids)
        if ok.sum() < cfg.ground_min_points:
            continue
        Xc = mapping.xyz[kf.pids[ok]] @ kf.T_cw[:3, :3].T + kf.T_cw[:3, 3]
        h = ground_height(Xc, kf.xy[ok], camera.size, camera.cx, camera.cy,
                          cfg.ground_max_tilt_deg, cfg.ground_min_points)
        frames.append(kf.frame)
        scales.append(np.nan if h is None else cfg.camera_height / h)
    order = np.argsort(frames, kind="stable")
    frames = list(np.asarray(frames)[order])
    sc = np.array(scales, dtype=np.float64)[order]
    if stats is not None:
        stats.ground_keyframes = int(np.isfinite(sc).sum())
    if not np.isfinite(sc).any():
        log.warning("camera height given but no ground plane found; scale left arbitrary")
        return traj
    if stats is not None:
        stats.metric_scale = float(np.nanmedian(sc))
    return apply_frame_scales(traj, smooth_scales(np.array(frames), sc, len(traj),
                                                  cfg.ground_window))

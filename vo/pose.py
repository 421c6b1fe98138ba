"""Two-view and 3D-2D geometry: essential matrix + chirality, pure-rotation guard, triangulation,
PnP. All pixel inputs are undistorted (see ``PinholeCamera.undistort_points``).

Pose convention inside this module: ``T_cw`` maps world points into the camera frame
(``x_c = R x_w + t``); a relative pose (R, t) maps camera-1 points into camera 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

METHODS = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` (``skew(v) @ u == cross(v, u)``) of a 3-vector, or the
    (n, 3, 3) stack of them for (n, 3) vectors."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def bearings(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit rays (N×3) through undistorted pixels."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    x = np.column_stack(((p[:, 0] - K[0, 2]) / K[0, 0], (p[:, 1] - K[1, 2]) / K[1, 1],
                         np.ones(len(p))))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def scaled_motion(T: np.ndarray, r: float) -> np.ndarray:
    """The rigid motion ``T`` (4×4) taken ``r`` times: rotation angle and translation scaled by
    ``r`` (constant velocity over ``r`` intervals; exact for pure rotations/translations)."""
    R = T[:3, :3]
    c = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    if c > 0.0:
        # angle below 90 deg: the axis from the skew part (exact for tiny angles too, where
        # cv2.Rodrigues rounds the rotation vector to zero)
        sv = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        sn = float(np.linalg.norm(sv))
        rvec = sv * (np.arctan2(sn, c) / sn if sn > 1e-15 else 1.0)
    else:
        rvec = cv2.Rodrigues(np.ascontiguousarray(R))[0].ravel()
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(np.ascontiguousarray(rvec * r).reshape(3, 1))[0]
    out[:3, 3] = T[:3, 3] * r
    return out


def project(T_cw: np.ndarray, X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N×2) and depths (N,) of world points ``X`` seen by camera ``T_cw``."""
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = np.column_stack((K[0, 0] * Xc[:, 0] / zs + K[0, 2], K[1, 1] * Xc[:, 1] / zs + K[1, 2]))
    return uv, z


def rotation_from_bearings(b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Least-squares rotation R with ``b2 ≈ R b1`` (Kabsch), for pure-rotation motion."""
    H = b1.T @ b2
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


def rotation_parallax(p1: np.ndarray, p2: np.ndarray, R: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Per-point pixel distance between ``p2`` and ``p1`` carried by the rotation alone."""
    if len(p1) == 0:
        return np.zeros(0)
    b = bearings(p1, K) @ R.T
    z = np.where(b[:, 2] > 1e-6, b[:, 2], 1e-6)
    u = np.column_stack((K[0, 0] * b[:, 0] / z + K[0, 2], K[1, 1] * b[:, 1] / z + K[1, 2]))
    return np.linalg.norm(u - p2, axis=1)


def epipolar_errors_px(T_21: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                       K: np.ndarray) -> np.ndarray:
    """Sampson distance (pixels, at the mean focal length) of each pair ``p1`` (camera 1) ->
    ``p2`` (camera 2) to the epipolar geometry of the relative pose ``T_21`` (camera 1 ->
    camera 2). With no baseline every pair scores 0 (any pair is consistent)."""
    if len(p1) == 0:
        return np.zeros(0)
    t = T_21[:3, 3]
    if np.linalg.norm(t) < 1e-12:
        return np.zeros(len(p1))
    E = skew(t) @ T_21[:3, :3]
    x1 = bearings(p1, K)
    x2 = bearings(p2, K)
    x1 = x1 / x1[:, 2:]
    x2 = x2 / x2[:, 2:]
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1)
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    f = 0.5 * (K[0, 0] + K[1, 1])
    return f * np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


@dataclass(frozen=True)
class RelativePose:
    """Camera 1 -> camera 2. ``kind``: ok | rotation (t = 0, too little parallax) | failed."""

    R: np.ndarray
    t: np.ndarray            # unit length when kind == "ok", zero otherwise
    inliers: np.ndarray      # bool mask over the input correspondences
    parallax_px: float       # median rotation-compensated flow of the inliers
    kind: str

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def relative_pose(p1: np.ndarray, p2: np.ndarray, K: np.ndarray, method: str = "magsac",
                  threshold: float = 1.0, prob: float = 0.999, min_inliers: int = 30,
                  min_parallax_px: float = 2.0) -> RelativePose:
    """Essential matrix (RANSAC or MAGSAC) and chirality-checked (R, t), with a degeneracy guard.

    Too few inliers gives ``failed`` (identity rotation). Too little parallax after removing the
    rotation gives ``rotation``: the rotation is kept (re-estimated from the rays of the inliers,
    where the essential matrix is ill-conditioned) and no translation is invented.
    """
    p1 = np.asarray(p1, dtype=np.float64).reshape(-1, 2)
    p2 = np.asarray(p2, dtype=np.float64).reshape(-1, 2)
    n = len(p1)
    none = np.zeros(n, dtype=bool)
    if n < max(8, min_inliers):
        return RelativePose(np.eye(3), np.zeros(3), none, 0.0, "failed")
    E, mask = cv2.findEssentialMat(p1, p2, K, method=METHODS[method], prob=prob,
                                   threshold=threshold)
    if E is None or mask is None or E.shape != (3, 3):
        return _rotation_only(p1, p2, K, threshold, min_inliers)
    n_in, R, t, mask2 = cv2.recoverPose(E, p1, p2, K, mask=mask.copy())
    inl = mask2.ravel() > 0
    if n_in < min_inliers:
        return _rotation_only(p1, p2, K, threshold, min_inliers)
    par = float(np.median(rotation_parallax(p1[inl], p2[inl], R, K)))
    if par < min_parallax_px:
        # Too little parallax for structure. Near-pure rotation: the rotation fitted to the
        # rays is exact; some translation: the essential matrix's rotation is the better one.
        rot = _rotation_only(p1, p2, K, threshold, min_inliers)
        if rot.kind == "rotation" and rot.parallax_px < 1.0:
            return rot
        return RelativePose(R, np.zeros(3), inl, par, "rotation")
    return RelativePose(R, t.ravel() / np.linalg.norm(t), inl, par, "ok")


def _rotation_only(p1: np.ndarray, p2: np.ndarray, K: np.ndarray, threshold: float,
                   min_inliers: int) -> RelativePose:
    n = len(p1)
    H, mask = cv2.findHomography(p1, p2, cv2.RANSAC, max(2.0, 2 * threshold))
    if H is None or mask is None or int(mask.sum()) < min_inliers:
        return RelativePose(np.eye(3), np.zeros(3), np.zeros(n, dtype=bool), 0.0, "failed")
    inl = mask.ravel() > 0
    R = rotation_from_bearings(bearings(p1[inl], K), bearings(p2[inl], K))
    res = rotation_parallax(p1, p2, R, K)
    inl = res < max(2.0, 2 * threshold)
    if inl.sum() < min_inliers:
        return RelativePose(np.eye(3), np.zeros(3), np.zeros(n, dtype=bool), 0.0, "failed")
    R = rotation_from_bearings(bearings(p1[inl], K), bearings(p2[inl], K))
    par = float(np.median(rotation_parallax(p1[inl], p2[inl], R, K)))
    return RelativePose(R, np.zeros(3), inl, par, "rotation")


def triangulate(T1_cw: np.ndarray, T2_cw: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                K: np.ndarray, max_reproj_px: float = 2.0,
                min_angle_deg: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """World points (N×3) from two views and a mask of the good ones.

    Good: in front of both cameras, reprojection error below ``max_reproj_px`` in both, and rays
    meeting at ``min_angle_deg`` or more (smaller angles give unreliable depth).
    """
    p1 = np.asarray(p1, dtype=np.float64).reshape(-1, 2)
    p2 = np.asarray(p2, dtype=np.float64).reshape(-1, 2)
    if len(p1) == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    P1 = K @ T1_cw[:3, :]
    P2 = K @ T2_cw[:3, :]
    Xh = cv2.triangulatePoints(P1, P2, p1.T, p2.T)
    w = Xh[3]
    w = np.where(np.abs(w) < 1e-12, 1e-12, w)
    X = (Xh[:3] / w).T
    uv1, z1 = project(T1_cw, X, K)
    uv2, z2 = project(T2_cw, X, K)
    e1 = np.linalg.norm(uv1 - p1, axis=1)
    e2 = np.linalg.norm(uv2 - p2, axis=1)
    c1 = inv_T(T1_cw)[:3, 3]
    c2 = inv_T(T2_cw)[:3, 3]
    r1 = X - c1
    r2 = X - c2
    cosang = np.sum(r1 * r2, axis=1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1)
                                       + 1e-12)
    ok = ((z1 > 0) & (z2 > 0) & (e1 < max_reproj_px) & (e2 < max_reproj_px)
          & (cosang < np.cos(np.deg2rad(min_angle_deg))) & np.all(np.isfinite(X), axis=1))
    return X, ok


@dataclass(frozen=True)
class PnPResult:
    T_cw: np.ndarray
    inliers: np.ndarray      # bool mask over the input correspondences
    ok: bool

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def solve_pnp(X: np.ndarray, uv: np.ndarray, K: np.ndarray, T_guess: np.ndarray | None = None,
              threshold: float = 2.0, iterations: int = 100, min_inliers: int = 15) -> PnPResult:
    """Camera pose from 3D-2D correspondences: RANSAC (EPnP samples), then LM on the inliers."""
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    n = len(X)
    fail = PnPResult(np.eye(4) if T_guess is None else T_guess, np.zeros(n, dtype=bool), False)
    if n < max(6, min_inliers):
        return fail
    ok, rvec, tvec, idx = cv2.solvePnPRansac(X, uv, K, None, iterationsCount=iterations,
                                             reprojectionError=threshold, confidence=0.999,
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or idx is None or len(idx) < min_inliers:
        return fail
    inl = np.zeros(n, dtype=bool)
    inl[idx.ravel()] = True
    for _ in range(2):
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        T = make_T(R, tvec)
        e, z = reprojection_errors(T, X, uv, K)
        new = (e < threshold) & (z > 0)
        if new.sum() < min_inliers:
            return fail
        if np.array_equal(new, inl):
            break
        inl = new
    return PnPResult(T, inl, True)


def reprojection_errors(T_cw: np.ndarray, X: np.ndarray, uv: np.ndarray,
                        K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pr, z = project(T_cw, X, K)
    return np.linalg.norm(pr - uv, axis=1), z


def refine_pose(T_cw: np.ndarray, X: np.ndarray, uv: np.ndarray, K: np.ndarray,
                threshold: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt pose refinement from ``T_cw`` on the points within ``threshold``."""
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    e, z = reprojection_errors(T_cw, X, uv, K)
    inl = (e < 2 * threshold) & (z > 0)
    if inl.sum() < 6:
        return T_cw, inl
    rvec, _ = cv2.Rodrigues(T_cw[:3, :3])
    tvec = T_cw[:3, 3].reshape(3, 1).copy()
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    T = make_T(cv2.Rodrigues(rvec)[0], tvec)
    e, z = reprojection_errors(T, X, uv, K)
    return T, (e < threshold) & (z > 0)


def _signed_sampson_px(T_21: np.ndarray, x1: np.ndarray, x2: np.ndarray, f: float) -> np.ndarray:
    """Signed Sampson distance (pixels at focal ``f``) of normalised points ``x1`` -> ``x2``
    (N×3, z = 1) to the epipolar geometry of ``T_21``."""
    t = T_21[:3, 3]
    E = skew(t) @ T_21[:3, :3]
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1)
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return f * num / np.sqrt(np.maximum(den, 1e-300))


def refine_pose_two_view(T_cw: np.ndarray, X: np.ndarray, uv: np.ndarray, T_ref_cw: np.ndarray,
                         p_ref: np.ndarray, p_cur: np.ndarray, K: np.ndarray,
                         threshold: float = 2.0, min_points: int = 6
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """Pose of a frame from a few map points and many 2D-2D matches to a reference view.

    Minimises (Huber, in pixels) the reprojection errors of the map points ``X`` seen at
    ``uv`` together with the Sampson distances of the matches ``p_ref`` (in the view
    ``T_ref_cw``) -> ``p_cur``: the matches fix the rotation and the direction of motion, the
    map points the length. For frames where PnP has too few points: a pose from the essential
    matrix and a predicted step length puts a rotation error straight into the points
    triangulated from it (and so into the scale of the map that follows).

    Starts from ``T_cw``; returns the pose and the inlier mask over ``X`` (error below
    ``threshold``), or ``None`` if fewer than ``min_points`` map points agree.
    """
    from scipy.optimize import least_squares

    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(X) < min_points:
        return None
    f = 0.5 * (K[0, 0] + K[1, 1])
    x1 = bearings(p_ref, K)
    x2 = bearings(p_cur, K)
    x1 = x1 / x1[:, 2:]
    x2 = x2 / x2[:, 2:]
    T_rc = inv_T(T_ref_cw)

    def pose(d: np.ndarray) -> np.ndarray:
        return make_T(cv2.Rodrigues(d[:3].reshape(3, 1))[0], d[3:]) @ T_cw

    def residuals(d: np.ndarray, use: np.ndarray, use_e: np.ndarray) -> np.ndarray:
        T = pose(d)
        pr, _ = project(T, X[use], K)
        return np.concatenate(((pr - uv[use]).ravel(),
                               _signed_sampson_px(T @ T_rc, x1[use_e], x2[use_e], f)))

    use = np.ones(len(X), dtype=bool)
    use_e = np.ones(len(x1), dtype=bool)
    d = np.zeros(6)
    for _ in range(2):
        d = least_squares(residuals, d, args=(use, use_e), loss="huber", f_scale=threshold,
                          x_scale="jac", max_nfev=50).x
        T = pose(d)
        e, z = reprojection_errors(T, X, uv, K)
        use = (e < threshold) & (z > 0)
        if use.sum() < min_points:
            return None
        use_e = np.abs(_signed_sampson_px(T @ T_rc, x1, x2, f)) < threshold
    return pose(d), use

"""A compact sliding-window bundle adjustment: Levenberg-Marquardt with the Schur complement.

Cameras are world->camera poses ``T_cw`` updated on the left (``T <- exp(d) T``, d = (w, v));
points are world xyz. The cost is the Huber-weighted squared reprojection error in pixels.
Windows are small (a handful of keyframes), so the reduced camera system is solved densely and
the point blocks (3×3 each) are eliminated in one vectorised pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.threads import one_blas_thread


@dataclass(frozen=True)
class BAProblem:
    poses: np.ndarray      # C×4×4 world->camera
    fixed: np.ndarray      # C bool: pose held constant (gauge and scale)
    points: np.ndarray     # P×3
    cam: np.ndarray        # O observation -> camera index
    pt: np.ndarray         # O observation -> point index
    uv: np.ndarray         # O×2 measured undistorted pixels
    centre_fixed: np.ndarray | None = None  # C bool: only the rotation varies (centre held)


@dataclass(frozen=True)
class BAResult:
    poses: np.ndarray
    points: np.ndarray
    errors: np.ndarray     # O reprojection errors (px) after the optimisation
    cost0: float
    cost: float
    iterations: int


def _skew(v: np.ndarray) -> np.ndarray:
    """N×3×3 cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack((np.stack((z, -v[:, 2], v[:, 1]), 1), np.stack((v[:, 2], z, -v[:, 0]), 1),
                     np.stack((-v[:, 1], v[:, 0], z), 1)), 1)


def _tmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a[n].T @ b[n]``."""
    return a.transpose(0, 2, 1) @ b


def _accum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum ``values`` (N×...) into ``n`` bins by ``index`` (faster than ``np.add.at``)."""
    shape = values.shape[1:]
    flat = values.reshape(len(values), int(np.prod(shape)))
    out = np.empty((n, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(index, weights=flat[:, c], minlength=n)
    return out.reshape((n, *shape))


def _se3_exp(d: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(d[:3].reshape(3, 1))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = d[3:]
    return T


def _residuals(poses, points, prob: BAProblem, fx, fy, cx, cy):
    R = poses[prob.cam, :3, :3]
    t = poses[prob.cam, :3, 3]
    Xc = (R @ points[prob.pt][:, :, None])[:, :, 0] + t
    z = np.where(np.abs(Xc[:, 2]) < 1e-9, 1e-9, Xc[:, 2])
    u = np.column_stack((fx * Xc[:, 0] / z + cx, fy * Xc[:, 1] / z + cy))
    return u - prob.uv, Xc, z, R


def _weights(err: np.ndarray, huber: float) -> np.ndarray:
    return np.where(err <= huber, 1.0, huber / np.maximum(err, 1e-12))


def _cost(r: np.ndarray, huber: float) -> float:
    e = np.linalg.norm(r, axis=1)
    return float(np.sum(np.where(e <= huber, 0.5 * e * e, huber * (e - 0.5 * huber))))


def bundle_adjust(prob: BAProblem, K: np.ndarray, iterations: int = 6,
                  huber_px: float = 1.5) -> BAResult:
    with one_blas_thread():
        return _bundle_adjust(prob, K, iterations, huber_px)


def _bundle_adjust(prob: BAProblem, K: np.ndarray, iterations: int,
                   huber_px: float) -> BAResult:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    poses = prob.poses.copy()
    points = prob.points.copy()
    C, P = len(poses), len(points)
    var = np.flatnonzero(~prob.fixed)
    vidx = np.full(C, -1)
    vidx[var] = np.arange(len(var))
    nv = len(var)
    r, Xc, z, R = _residuals(poses, points, prob, fx, fy, cx, cy)
    cost0 = cost = _cost(r, huber_px)
    lam = 1e-3
    it = 0
    for _ in range(iterations):
        it += 1
        w = _weights(np.linalg.norm(r, axis=1), huber_px)
        # projection Jacobian d(u,v)/d(Xc): O×2×3
        Jp = np.zeros((len(r), 2, 3))
        Jp[:, 0, 0] = fx / z
        Jp[:, 0, 2] = -fx * Xc[:, 0] / z**2
        Jp[:, 1, 1] = fy / z
        Jp[:, 1, 2] = -fy * Xc[:, 1] / z**2
        Jx = Jp @ R                                         # wrt point, O×2×3
        Jc = np.concatenate((Jp @ -_skew(Xc), Jp), axis=2)  # wrt (w, v), O×2×6
        if prob.centre_fixed is not None:
            # with T <- exp(w, 0) T the camera centre does not move: drop the v columns
            Jc[prob.centre_fixed[prob.cam], :, 3:] = 0.0
        wJx = Jx * w[:, None, None]
        V = _accum(prob.pt, _tmul(wJx, Jx), P)                       # P×3×3
        gx = _accum(prob.pt, -(wJx.transpose(0, 2, 1) @ r[:, :, None])[:, :, 0], P)
        o = vidx[prob.cam] >= 0
        ci = vidx[prob.cam[o]]
        wJc = Jc[o] * w[o, None, None]
        U = _accum(ci, _tmul(wJc, Jc[o]), nv)                        # nv×6×6
        if prob.centre_fixed is not None:
            for k in np.flatnonzero(prob.centre_fixed[var]):
                U[k, 3:, 3:] += np.eye(3)                             # v stays 0
        gc = _accum(ci, -(wJc.transpose(0, 2, 1) @ r[o][:, :, None])[:, :, 0], nv)
        A = _accum(prob.pt[o] * nv + ci, _tmul(wJc, Jx[o]), P * nv)  # (P·nv)×6×3
        A = A.reshape(P, nv, 6, 3).reshape(P, nv * 6, 3)
        improved = False
        for _ in range(5):
            Vd = V + lam * (np.einsum("nii->ni", V)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
            Vinv = np.linalg.inv(Vd)
            Ud = U + lam * np.einsum("nii->ni", U)[:, :, None] * np.eye(6)
            S = np.zeros((nv * 6, nv * 6))
            for k in range(nv):
                S[6 * k:6 * k + 6, 6 * k:6 * k + 6] = Ud[k]
            AV = A @ Vinv                                   # P×6nv×3
            m6 = nv * 6
            S -= AV.transpose(1, 0, 2).reshape(m6, -1) @ A.transpose(1, 0, 2).reshape(m6, -1).T
            b = gc.reshape(-1) - (AV @ gx[:, :, None]).sum(axis=0)[:, 0]
            try:
                dc = np.linalg.solve(S, b) if nv else np.zeros(0)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            rhs = gx - (A.transpose(0, 2, 1) @ dc)                     # P×3
            dx = (Vinv @ rhs[:, :, None])[:, :, 0]
            new_poses = poses.copy()
            for k, c in enumerate(var):
                new_poses[c] = _se3_exp(dc[6 * k:6 * k + 6]) @ poses[c]
            new_points = points + dx
            r2, Xc2, z2, R2 = _residuals(new_poses, new_points, prob, fx, fy, cx, cy)
            c2 = _cost(r2, huber_px)
            if c2 < cost:
                poses, points, r, Xc, z, R, cost = new_poses, new_points, r2, Xc2, z2, R2, c2
                lam = max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 10
        if not improved or abs(cost0 - cost) < 1e-12:
            break
    return BAResult(poses, points, np.linalg.norm(r, axis=1), cost0, cost, it)


def adjust_window(keyframes: list, mapping, K: np.ndarray, n_fixed: int = 1,
                  iterations: int = 6, huber_px: float = 1.5,
                  outlier_px: float = 4.0) -> BAResult | None:
    """Bundle-adjust ``keyframes`` (``vo.vomap.Keyframe``, oldest first) and the map points
    (``vo.vomap.MapPoints``) seen by two or more of them, in place.

    The oldest ``n_fixed`` keyframes are held and the next one keeps its centre (only its
    rotation moves): together they fix the gauge and the scale, while the rotation of the
    second keyframe (of the two-view start, at first) is still refined. Observations
    left with an error above ``outlier_px`` are detached; points behind a camera are dropped.
    """
    if len(keyframes) <= n_fixed + 1:
        return None
    cams, pts, uvs, rows = [], [], [], []
    for c, kf in enumerate(keyframes):
        idx = np.flatnonzero(mapping.valid(kf.pids))
        cams.append(np.full(len(idx), c))
        pts.append(kf.pids[idx])
        uvs.append(kf.xy[idx])
        rows.append(idx)
    cam = np.concatenate(cams)
    pid = np.concatenate(pts)
    uv = np.concatenate(uvs)
    row = np.concatenate(rows)
    uniq, inv, counts = np.unique(pid, return_inverse=True, return_counts=True)
    keep = counts[inv] >= 2
    if keep.sum() < 20:
        return None
    cam, pid, uv, row = cam[keep], pid[keep], uv[keep], row[keep]
    uniq, pt = np.unique(pid, return_inverse=True)
    fixed = np.zeros(len(keyframes), dtype=bool)
    fixed[:n_fixed] = True
    centre = np.zeros(len(keyframes), dtype=bool)
    centre[n_fixed] = True
    prob = BAProblem(np.stack([kf.T_cw for kf in keyframes]), fixed, mapping.xyz[uniq].copy(),
                     cam, pt, uv, centre)
    res = bundle_adjust(prob, K, iterations, huber_px)
    for c, kf in enumerate(keyframes):
        if not fixed[c]:
            kf.T_cw = res.poses[c]
    mapping.xyz[uniq] = res.points
    bad = res.errors > outlier_px
    for o in np.flatnonzero(bad):
        keyframes[cam[o]].pids[row[o]] = -1
    # points behind any camera of the window
    Xc = np.einsum("nij,nj->ni", res.poses[cam, :3, :3], res.points[pt]) + res.poses[cam, :3, 3]
    behind = np.unique(uniq[pt[Xc[:, 2] <= 0]])
    mapping.alive[behind] = False
    return res

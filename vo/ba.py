"""A compact sliding-window bundle adjustment: Levenberg-Marquardt with the Schur complement.

Cameras are world->camera poses ``T_cw`` updated on the left (``T <- exp(d) T``, d = (w, v));
points are world xyz. The cost is the Huber-weighted squared reprojection error in pixels.
Windows are small (a handful of keyframes), so the reduced camera system is solved densely and
the point blocks (3×3 each) are eliminated in one vectorised pass.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from vo.pose import skew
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
    # soft prior on the translation part of T_cw: C×3 values (NaN rows: no prior) and their
    # standard deviation, in map units (a stand-in for what older keyframes knew)
    prior_t: np.ndarray | None = None
    prior_sigma: float = 0.0


@dataclass(frozen=True)
class BAResult:
    poses: np.ndarray
    points: np.ndarray
    errors: np.ndarray     # O reprojection errors (px) after the optimisation
    cost0: float
    cost: float
    iterations: int


def _inv3(M: np.ndarray) -> np.ndarray:
    """Batched inverse of N×3×3 matrices by the adjugate (LAPACK per 3×3 is far slower)."""
    a, b, c = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    d, e, f = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
    g, h, i = M[:, 2, 0], M[:, 2, 1], M[:, 2, 2]
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    out = np.empty_like(M)
    out[:, 0, 0], out[:, 1, 0], out[:, 2, 0] = A, B, C
    out[:, 0, 1], out[:, 1, 1], out[:, 2, 1] = c * h - b * i, a * i - c * g, b * g - a * h
    out[:, 0, 2], out[:, 1, 2], out[:, 2, 2] = b * f - c * e, c * d - a * f, a * e - b * d
    return out / det[:, None, None]


class _SegmentSum:
    """Sums of per-observation values into ``n`` bins by a fixed ``index``: the observations
    are sorted once, then every sum is one ``np.add.reduceat`` (much faster than ``np.add.at``
    or one ``bincount`` per matrix entry)."""

    def __init__(self, index: np.ndarray, n: int) -> None:
        self.order = None if np.all(index[1:] >= index[:-1]) else np.argsort(index, kind="stable")
        s = index if self.order is None else index[self.order]
        self.starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]]) if len(s) else np.zeros(0, int)
        self.keys = s[self.starts]
        self.n = n

    def __call__(self, values: np.ndarray) -> np.ndarray:
        out = np.zeros((self.n, *values.shape[1:]))
        if len(self.starts):
            v = values if self.order is None else values[self.order]
            out[self.keys] = np.add.reduceat(v, self.starts, axis=0)
        return out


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


def _jacobians(Xc: np.ndarray, z: np.ndarray, R: np.ndarray, fx: float,
               fy: float) -> np.ndarray:
    """O×2×9 Jacobian of the pixel projection wrt the camera update (w, v) — left
    perturbation, so d(Xc)/dw = -[Xc]x and d(Xc)/dv = I — and wrt the world point."""
    x, y = Xc[:, 0], Xc[:, 1]
    iz = 1.0 / z
    xz, yz = x * iz, y * iz
    a, b = fx * iz, fy * iz
    zero = np.zeros_like(z)
    u = np.column_stack((-fx * xz * yz, fx * (1.0 + xz * xz), -fx * yz, a, zero, -a * xz,
                         a[:, None] * (R[:, 0] - xz[:, None] * R[:, 2])))
    v = np.column_stack((-fy * (1.0 + yz * yz), fy * xz * yz, fy * xz, zero, b, -b * yz,
                         b[:, None] * (R[:, 1] - yz[:, None] * R[:, 2])))
    return np.stack((u, v), axis=1)


def _weights(err: np.ndarray, huber: float) -> np.ndarray:
    return np.where(err <= huber, 1.0, huber / np.maximum(err, 1e-12))


def _cost(r: np.ndarray, huber: float) -> float:
    e = np.linalg.norm(r, axis=1)
    return float(np.sum(np.where(e <= huber, 0.5 * e * e, huber * (e - 0.5 * huber))))


def bundle_adjust(prob: BAProblem, K: np.ndarray, iterations: int = 6,
                  huber_px: float = 1.5, rel_tol: float = 0.0) -> BAResult:
    """Levenberg-Marquardt over ``prob``: at most ``iterations`` steps, stopping early once a
    step lowers the cost by less than ``rel_tol`` of it (0: run them all)."""
    with one_blas_thread():
        return _bundle_adjust(prob, K, iterations, huber_px, rel_tol)


def _bundle_adjust(prob: BAProblem, K: np.ndarray, iterations: int,
                   huber_px: float, rel_tol: float = 0.0) -> BAResult:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # observations sorted by point: the per-point sums are then contiguous segments
    perm = np.argsort(prob.pt, kind="stable")
    prob = dataclasses.replace(prob, cam=prob.cam[perm], pt=prob.pt[perm], uv=prob.uv[perm])
    poses = prob.poses.copy()
    points = prob.points.copy()
    C, P = len(poses), len(points)
    var = np.flatnonzero(~prob.fixed)
    vidx = np.full(C, -1)
    vidx[var] = np.arange(len(var))
    nv = len(var)
    m6 = 6 * nv
    o = vidx[prob.cam] >= 0                 # observations by a camera that moves
    ci, po = vidx[prob.cam[o]], prob.pt[o]
    by_pt, by_pt_var = _SegmentSum(prob.pt, P), _SegmentSum(po, P)
    # per-camera sums (a handful of cameras): one-hot matrix products, all observations / the
    # moving cameras' ones
    onehot_all = np.zeros((nv, len(prob.cam)))
    onehot_all[ci, np.flatnonzero(o)] = 1.0
    onehot = np.zeros((nv, len(ci)))
    onehot[ci, np.arange(len(ci))] = 1.0
    eye3, eye6 = np.eye(3), np.eye(6)
    cfix = None if prob.centre_fixed is None else prob.centre_fixed[prob.cam]
    pri = (None if prob.prior_t is None or prob.prior_sigma <= 0
           else np.flatnonzero(~prob.fixed & np.isfinite(prob.prior_t).all(axis=1)
                               & (np.ones(C, dtype=bool) if prob.centre_fixed is None
                                  else ~prob.centre_fixed)))
    if pri is not None and len(pri) == 0:
        pri = None

    def prior_cost(P: np.ndarray) -> float:
        if pri is None:
            return 0.0
        d = (P[pri, :3, 3] - prob.prior_t[pri]) / prob.prior_sigma
        return 0.5 * float(np.sum(d * d))

    r, Xc, z, R = _residuals(poses, points, prob, fx, fy, cx, cy)
    cost0 = cost = _cost(r, huber_px) + prior_cost(poses)
    lam = 1e-3
    it = 0
    for _ in range(iterations):
        it += 1
        w = _weights(np.linalg.norm(r, axis=1), huber_px)
        J = _jacobians(Xc, z, R, fx, fy)
        if cfix is not None:
            J[cfix, :, 3:6] = 0.0               # T <- exp(w, 0) T keeps the centre: no v
        wJ = J * w[:, None, None]
        wJt = wJ.transpose(0, 2, 1)
        H = wJt @ J                                               # O×9×9
        g = -(wJt @ r[:, :, None])[:, :, 0]                       # O×9
        V = by_pt(H[:, 6:, 6:])                                   # P×3×3
        gx = by_pt(g[:, 6:])                                      # P×3
        U = (onehot_all @ H.reshape(len(H), 81)).reshape(nv, 9, 9)[:, :6, :6].copy()
        if prob.centre_fixed is not None:
            for k in np.flatnonzero(prob.centre_fixed[var]):
                U[k, 3:, 3:] += eye3                              # v stays 0
        gc = onehot_all @ g[:, :6]                                # nv×6
        if pri is not None:
            # t' = t - [t]x w + v under T <- exp(w, v) T: Jacobian [-[t]x, I] / sigma
            for c in pri:
                t = poses[c, :3, 3]
                Jp = np.hstack((-skew(t), eye3)) / prob.prior_sigma
                rp = (t - prob.prior_t[c]) / prob.prior_sigma
                U[vidx[c]] += Jp.T @ Jp
                gc[vidx[c]] -= Jp.T @ rp
        W = H[o, :6, 6:]                                          # camera-point blocks
        improved = small = False
        for _ in range(5):
            Vd = V + lam * (np.einsum("nii->ni", V)[:, :, None] * eye3 + 1e-9 * eye3)
            Vinv = _inv3(Vd)
            Ud = U + lam * np.einsum("nii->ni", U)[:, :, None] * eye6
            # reduced camera system S dc = b (Schur complement of the point blocks)
            Y = W @ Vinv[po]                                          # W V^-1 per obs
            Ad = np.zeros((nv, 6, P, 3))
            Yd = np.zeros((nv, 6, P, 3))
            Ad[ci, :, po] = W
            Yd[ci, :, po] = Y
            S = -(Yd.reshape(m6, 3 * P) @ Ad.reshape(m6, 3 * P).T)
            for k in range(nv):
                S[6 * k:6 * k + 6, 6 * k:6 * k + 6] += Ud[k]
            b = (gc - onehot @ (Y @ gx[po][:, :, None])[:, :, 0]).reshape(-1)
            try:
                dc = np.linalg.solve(S, b) if nv else np.zeros(0)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dc6 = dc.reshape(nv, 6)
            rhs = gx - by_pt_var((dc6[ci][:, None, :] @ W)[:, 0])      # P×3
            dx = (Vinv @ rhs[:, :, None])[:, :, 0]
            new_poses = poses.copy()
            for k, c in enumerate(var):
                new_poses[c] = _se3_exp(dc6[k]) @ poses[c]
            new_points = points + dx
            r2, Xc2, z2, R2 = _residuals(new_poses, new_points, prob, fx, fy, cx, cy)
            c2 = _cost(r2, huber_px) + prior_cost(new_poses)
            if c2 < cost:
                small = cost - c2 < rel_tol * cost
                poses, points, r, Xc, z, R, cost = new_poses, new_points, r2, Xc2, z2, R2, c2
                lam = max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 10
        if not improved or small or abs(cost0 - cost) < 1e-12:
            break
    errors = np.empty(len(perm))
    errors[perm] = np.linalg.norm(r, axis=1)          # in the caller's observation order
    return BAResult(poses, points, errors, cost0, cost, it)


@dataclass(frozen=True)
class WindowJob:
    """A window's bundle adjustment, built from the map (:func:`build_window`), solved anywhere
    (:func:`solve_window`, on copies: safe in another thread while the map is only read) and
    written back (:func:`apply_window`) before anything else changes the map."""

    keyframes: list
    prob: BAProblem
    uniq: np.ndarray       # map point ids of the problem's points
    row: np.ndarray        # per observation: feature index in its keyframe


def build_window(keyframes: list, mapping, n_fixed: int = 1) -> WindowJob | None:
    """The problem for ``keyframes`` (``vo.vomap.Keyframe``, oldest first) and the map points
    (``vo.vomap.MapPoints``) seen by two or more of them; ``None`` if there is too little.

    The oldest ``n_fixed`` keyframes are held and the next one keeps its centre (only its
    rotation moves): together they fix the gauge and the scale, while the rotation of the
    second keyframe (of the two-view start, at first) is still refined.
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
    return WindowJob(list(keyframes), prob, uniq, row)


def with_translation_prior(job: WindowJob, rel_sigma: float) -> WindowJob:
    """``job`` with a soft prior holding each keyframe that earlier windows already adjusted
    (all but the newest) near its current translation, with a standard deviation of
    ``rel_sigma`` times the window's mean keyframe spacing: what the keyframes that left the
    window saw is then not forgotten at once (an approximation of their marginalisation)."""
    P = job.prob.poses
    c = np.einsum("nji,nj->ni", P[:, :3, :3], -P[:, :3, 3])       # centres
    spacing = float(np.mean(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    if not spacing > 0:
        return job
    prior = P[:, :3, 3].copy()
    prior[-1] = np.nan                                             # the newest: PnP pose only
    prob = dataclasses.replace(job.prob, prior_t=prior, prior_sigma=rel_sigma * spacing)
    return dataclasses.replace(job, prob=prob)


def solve_window(job: WindowJob, K: np.ndarray, iterations: int = 6,
                 huber_px: float = 1.5, rel_tol: float = 0.0) -> BAResult:
    return bundle_adjust(job.prob, K, iterations, huber_px, rel_tol)


def apply_window(job: WindowJob, res: BAResult, mapping, outlier_px: float = 4.0) -> None:
    """Write the solution back: poses, points; observations left with an error above
    ``outlier_px`` are detached and points behind a camera of the window dropped."""
    prob, keyframes = job.prob, job.keyframes
    for c, kf in enumerate(keyframes):
        if not prob.fixed[c]:
            kf.T_cw = res.poses[c]
    mapping.xyz[job.uniq] = res.points
    for o in np.flatnonzero(res.errors > outlier_px):
        keyframes[prob.cam[o]].pids[job.row[o]] = -1
    cam, pt = prob.cam, prob.pt
    Xc = np.einsum("nij,nj->ni", res.poses[cam, :3, :3], res.points[pt]) + res.poses[cam, :3, 3]
    behind = np.unique(job.uniq[pt[Xc[:, 2] <= 0]])
    mapping.alive[behind] = False


def adjust_window(keyframes: list, mapping, K: np.ndarray, n_fixed: int = 1,
                  iterations: int = 6, huber_px: float = 1.5,
                  outlier_px: float = 4.0) -> BAResult | None:
    """Bundle-adjust ``keyframes`` and their shared map points in place (build, solve, apply)."""
    job = build_window(keyframes, mapping, n_fixed)
    if job is None:
        return None
    res = solve_window(job, K, iterations, huber_px)
    apply_window(job, res, mapping, outlier_px)
    return res

"""Loop closure candidates and their verification, over the VO's keyframes as data
(:class:`vo.vomap.MapSnapshot`).

1. Candidates: the VLAD vector of each keyframe (retrieval.vlad over a vocabulary trained on the
   run's own keyframe descriptors, or one given) against earlier keyframes that are at least
   ``loop_min_separation_s`` older and not covisible with it; the ``loop_top_k`` nearest.
2. Verification of a candidate pair (earlier a, later b): ratio-test matches of their
   descriptors, essential-matrix inliers (vo.pose.relative_pose), then the matches whose
   features both carry triangulated map points give two 3-D point sets, one in each camera's
   frame and each in its own (drifted) map units; a 3-point RANSAC similarity (Umeyama) with
   reprojection inliers in both images gives the relative pose and scale. A candidate becomes a
   loop only when every stage passes.

The loop's measurement is the Sim(3) ``inv(X_a) @ X_b`` (b's camera into a's), ready to be a
:class:`mapping.posegraph.PoseGraph` edge.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mapping import MapError
from mapping.config import MapConfig
from vo.pose import skew


@dataclass(frozen=True)
class LoopClosure:
    a: int                 # earlier keyframe id
    b: int                 # later keyframe id
    T: np.ndarray          # 4x4 rigid part of inv(X_a) @ X_b (translation in a's units)
    s: float               # scale ratio s_b / s_a (b's units -> a's units)
    matches: int           # ratio-test matches
    inliers: int           # essential-matrix inliers
    points: int            # 3-D correspondences agreeing with the similarity
    reproj_px: float       # median reprojection error of those (both images)
    vlad_distance: float
    pid_pairs: np.ndarray  # (points, 2) map-point ids (a's, b's) of the agreeing points


@dataclass(frozen=True)
class LoopSearch:
    loops: tuple[LoopClosure, ...]
    n_candidates: int                      # pairs verified
    rejected: tuple[tuple[int, int, str], ...]   # (a, b, stage that failed)
    seconds: float


# ---------------------------------------------------------------------------------------------
# candidates

def keyframe_vlads(snapshot, vocab=None, seed: int = 0, max_total: int = 50_000,
                   ) -> tuple[object, np.ndarray]:
    """(vocabulary, K×D VLAD matrix) of the snapshot's keyframes (retrieval.vlad)."""
    from retrieval.vlad import vlad
    from retrieval.vocabulary import sample_descriptors, train_vocabulary

    kfs = snapshot.keyframes
    if any(kf.desc is None for kf in kfs):
        raise MapError("loop closure needs keyframe descriptors: run the VO with a descriptor "
                       "matcher (--matcher bf or flann), not KLT")
    descs = [np.asarray(kf.desc, dtype=np.float32) for kf in kfs]
    if vocab is None:
        # 64 words: the thesis' VLAD vocabulary size (retrieval.config.RetrievalConfig)
        vocab = train_vocabulary(sample_descriptors(descs, 100, seed, max_total), k=64,
                                 seed=seed)
    return vocab, np.stack([vlad(d, vocab) for d in descs])


def loop_candidates(snapshot, V: np.ndarray, cfg: MapConfig) -> list[tuple[int, int, float]]:
    """(a, b, distance) keyframe-index pairs: for each keyframe b, its ``loop_top_k`` VLAD
    neighbours among keyframes older by ``loop_min_separation_s`` and not covisible with b."""
    kfs = snapshot.keyframes
    ts = np.array([kf.timestamp for kf in kfs])
    pos = {kf.id: n for n, kf in enumerate(kfs)}
    sq = (V.astype(np.float64) ** 2).sum(1)
    G = V @ V.T                     # all inner products in one product (was one per keyframe)
    out = []
    for b in range(len(kfs)):
        older = np.flatnonzero(ts <= ts[b] - cfg.loop_min_separation_s)
        if len(older) == 0:
            continue
        cov = {pos[c] for c in kfs[b].covisible if c in pos}
        older = np.array([a for a in older if a not in cov], dtype=np.int64)
        if len(older) == 0:
            continue
        d2 = sq[older] - 2.0 * G[older, b] + sq[b]
        best = np.argsort(d2, kind="stable")[: cfg.loop_top_k]
        out.extend((int(older[k]), b, float(np.sqrt(max(d2[k], 0.0)))) for k in best)
    return out


# ---------------------------------------------------------------------------------------------
# verification

def _cam_points(snapshot, kf, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame map points of features ``idx`` of ``kf`` and which of them exist."""
    pids = kf.pids[idx]
    ok = pids >= 0
    ok[ok] = snapshot.point_alive[pids[ok]]
    X = np.zeros((len(idx), 3))
    X[ok] = snapshot.points[pids[ok]]
    T_cw = np.linalg.inv(kf.T_wc)
    P = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    ok &= P[:, 2] > 0
    return P, ok


def _with_points(snapshot, kf) -> np.ndarray:
    """Indices of ``kf``'s features that observe a live map point."""
    ok = kf.pids >= 0
    ok[ok] = snapshot.point_alive[kf.pids[ok]]
    return np.flatnonzero(ok)


def _project(K: np.ndarray, P: np.ndarray) -> np.ndarray:
    z = np.maximum(P[:, 2:3], 1e-9)
    return (P[:, :2] / z) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def similarity_ransac(Pa: np.ndarray, Pb: np.ndarray, xa: np.ndarray, xb: np.ndarray,
                      K: np.ndarray, max_px: float, iterations: int = 300, seed: int = 0,
                      ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(R, t, s, inliers) with ``Pa ~ s R Pb + t``: 3-point Umeyama samples scored by the
    reprojection error of each point in both images (``xa``, ``xb`` its observed pixels), then
    refitted on all inliers. Inliers must reproject within ``max_px`` in both images."""
    from vo.evaluate import umeyama

    n = len(Pa)
    best = np.zeros(n, dtype=bool)
    if n < 3:
        return np.eye(3), np.zeros(3), 1.0, best
    rng = np.random.default_rng(seed)

    def inliers(R, t, s):
        pa = s * Pb @ R.T + t
        pb = ((Pa - t) @ R) / s
        good = (pa[:, 2] > 0) & (pb[:, 2] > 0)
        ea = np.linalg.norm(_project(K, pa) - xa, axis=1)
        eb = np.linalg.norm(_project(K, pb) - xb, axis=1)
        return good & (ea < max_px) & (eb < max_px), np.maximum(ea, eb)

    # hypotheses in batches of 50 (batched 3-point Umeyama, batched scoring), until the best
    # inlier fraction w makes more unlikely to help: log(1 - 0.999) / log(1 - w^3) samples
    # (Fischler & Bolles' adaptive count), at most ``iterations``
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    best_count, done = 0, 0
    while done < iterations:
        m = min(50, iterations - done)
        picks = np.argsort(rng.random((m, n)), axis=1)[:, :3]
        done += m
        Rs, ts, ss = _umeyama_batch(Pb[picks], Pa[picks])
        ok = np.isfinite(ss) & (ss > 0)
        if ok.any():
            Rs, ts, ss = Rs[ok], ts[ok], ss[ok]
            pa = ss[:, None, None] * np.einsum("mij,nj->mni", Rs, Pb) + ts[:, None, :]
            pb = np.einsum("mji,mnj->mni", Rs, Pa[None] - ts[:, None, :]) / ss[:, None, None]
            za, zb = pa[..., 2], pb[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                ea = np.hypot(fx * pa[..., 0] / za + cx - xa[None, :, 0],
                              fy * pa[..., 1] / za + cy - xa[None, :, 1])
                eb = np.hypot(fx * pb[..., 0] / zb + cx - xb[None, :, 0],
                              fy * pb[..., 1] / zb + cy - xb[None, :, 1])
            inl = (za > 0) & (zb > 0) & (ea < max_px) & (eb < max_px)
            counts = inl.sum(1)
            k = int(np.argmax(counts))
            if counts[k] > best_count:
                best, best_count = inl[k], int(counts[k])
        w = best_count / n
        if w >= 1.0 or (w > 0 and np.log(1e-3) / np.log(1 - w ** 3) <= done):
            break
    if best.sum() < 3:
        return np.eye(3), np.zeros(3), 1.0, np.zeros(n, dtype=bool)
    # Umeyama weighs 3-D errors, which far (depth-uncertain) points dominate; the refinement
    # minimises what the inlier test measures: reprojection errors in both images (as ORB-SLAM's
    # Sim(3) optimisation does).
    R, t, s = umeyama(Pb[best], Pa[best])
    for _ in range(2):
        R, t, s = refine_similarity(R, t, s, Pa[best], Pb[best], xa[best], xb[best], K)
        inl, _ = inliers(R, t, s)
        if inl.sum() < 3:
            break
        best = inl
    inl, _ = inliers(R, t, s)
    return R, t, s, inl


def _umeyama_batch(src: np.ndarray, dst: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Umeyama (R, t, s) with ``dst ~ s R src + t`` for M point sets at once (M×k×3 each);
    degenerate sets get scale NaN."""
    mx, my = src.mean(1), dst.mean(1)
    xc, yc = src - mx[:, None], dst - my[:, None]
    var_x = (xc * xc).sum(2).mean(1)
    cov = np.einsum("mki,mkj->mij", yc, xc) / src.shape[1]
    U, d, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign[sign == 0] = 1.0
    S = np.tile(np.eye(3), (len(src), 1, 1))
    S[:, 2, 2] = sign
    R = U @ S @ Vt
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.einsum("mi,mi->m", d, np.diagonal(S, axis1=1, axis2=2)) / var_x
    s[~(var_x > 1e-18)] = np.nan
    t = my - s[:, None] * np.einsum("mij,mj->mi", R, mx)
    return R, t, s


def _proj_jac(K: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of camera points P (n, 3) and d(pixel)/dP (n, 2, 3)."""
    z = np.maximum(P[:, 2], 1e-9)
    fx, fy = K[0, 0], K[1, 1]
    u = np.stack([fx * P[:, 0] / z + K[0, 2], fy * P[:, 1] / z + K[1, 2]], 1)
    J = np.zeros((len(P), 2, 3))
    J[:, 0, 0] = fx / z
    J[:, 0, 2] = -fx * P[:, 0] / z ** 2
    J[:, 1, 1] = fy / z
    J[:, 1, 2] = -fy * P[:, 1] / z ** 2
    return u, J


def refine_similarity(R: np.ndarray, t: np.ndarray, s: float, Pa: np.ndarray, Pb: np.ndarray,
                      xa: np.ndarray, xb: np.ndarray, K: np.ndarray, iterations: int = 20,
                      ) -> tuple[np.ndarray, np.ndarray, float]:
    """Robust (Huber, 1 px) refinement of ``Pa ~ s R Pb + t`` on the reprojection errors of
    every point in both images: damped Gauss-Newton with analytic Jacobians on the increments
    ``R <- exp(w) R, t <- t + dt, s <- s exp(sigma)``, Huber by reweighting each pixel
    coordinate (the loss scipy's ``least_squares(loss="huber")`` applies), the scale ratio kept
    within e^-5 .. e^5."""
    from scipy.spatial.transform import Rotation

    def residuals(R_, t_, s_):
        q = s_ * Pb @ R_.T
        ua, Ja = _proj_jac(K, q + t_)
        u_ = Pa - t_
        pb = (u_ @ R_) / s_
        ub, Jb = _proj_jac(K, pb)
        return np.concatenate([(ua - xa).ravel(), (ub - xb).ravel()]), (q, Ja, u_, pb, Jb)

    def cost(r):
        a = np.abs(r)
        return float(np.sum(np.where(a <= 1.0, 0.5 * r * r, a - 0.5)))

    R, t, s = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64), float(s)
    s = float(np.exp(np.clip(np.log(s), -4.0, 4.0)))
    r, parts = residuals(R, t, s)
    c = cost(r)
    lam = 1e-4
    n = len(Pa)
    for _ in range(iterations):
        q, Ja, u_, pb, Jb = parts
        # d pa / d(w, dt, sigma) = [-[q]x, I, q]; d pb / d(...) = [R^T [u]x / s, -R^T / s, -pb]
        Da = np.concatenate([-skew(q), np.broadcast_to(np.eye(3), (n, 3, 3)), q[:, :, None]],
                            axis=2)
        Db = np.concatenate([R.T[None] @ skew(u_) / s, np.broadcast_to(-R.T / s, (n, 3, 3)),
                             -pb[:, :, None]], axis=2)
        J = np.concatenate([(Ja @ Da).reshape(-1, 7), (Jb @ Db).reshape(-1, 7)])
        a = np.abs(r)
        w = np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-12))
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        improved = False
        while lam < 1e8:
            dx = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
            R2 = Rotation.from_rotvec(dx[:3]).as_matrix() @ R
            t2 = t + dx[3:6]
            s2 = float(np.exp(np.clip(np.log(s) + dx[6], -5.0, 5.0)))
            r2, parts2 = residuals(R2, t2, s2)
            c2 = cost(r2)
            if c2 <= c:
                improved = True
                break
            lam *= 10
        if not improved:
            break
        rel = (c - c2) / max(c, 1e-300)
        R, t, s, r, parts, c = R2, t2, s2, r2, parts2, c2
        lam = max(lam / 10, 1e-7)
        if rel < 1e-6 or np.abs(dx).max() < 1e-10:
            break
    return R, t, s


def verify_loop(snapshot, a: int, b: int, cfg: MapConfig, vlad_distance: float = 0.0,
                ) -> LoopClosure | str:
    """Verify keyframes ``a`` (earlier) and ``b`` (indices into ``snapshot.keyframes``): a
    :class:`LoopClosure`, or the name of the stage that failed."""
    from vo.matching import DescriptorMatcher
    from vo.pose import relative_pose

    ka, kb = snapshot.keyframes[a], snapshot.keyframes[b]
    binary = ka.desc.dtype == np.uint8
    # only features with a triangulated map point take part: the similarity needs 3-D points
    # in both keyframes, and matching ~1/3 of the features is ~9x cheaper
    fa, fb = _with_points(snapshot, ka), _with_points(snapshot, kb)
    if min(len(fa), len(fb)) < cfg.loop_min_matches:
        return "points"
    m = DescriptorMatcher("bf", binary=binary, ratio=cfg.ratio, mutual=True).match(
        kb.desc[fb], ka.desc[fa])
    if len(m) < cfg.loop_min_matches:
        return "matches"
    K = snapshot.camera.K
    ib, ia = fb[m.query_idx], fa[m.train_idx]
    rp = relative_pose(ka.xy[ia], kb.xy[ib], K, threshold=1.5, min_inliers=cfg.loop_min_inliers,
                       min_parallax_px=0.0)
    if rp.kind == "failed" or rp.n_inliers < cfg.loop_min_inliers:
        return "essential"
    ia, ib = ia[rp.inliers], ib[rp.inliers]
    Pa, oka = _cam_points(snapshot, ka, ia)
    Pb, okb = _cam_points(snapshot, kb, ib)
    ok = oka & okb
    if ok.sum() < cfg.loop_min_points:
        return "points"
    ia, ib = ia[ok], ib[ok]
    Pa, Pb, xa, xb = Pa[ok], Pb[ok], ka.xy[ia], kb.xy[ib]
    R, t, s, inl = similarity_ransac(Pa, Pb, xa, xb, K, cfg.loop_max_reproj_px,
                                     seed=a * 100003 + b)
    if inl.sum() < cfg.loop_min_points:
        return "similarity"
    pa = s * Pb[inl] @ R.T + t
    err = np.linalg.norm(_project(K, pa) - xa[inl], axis=1)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return LoopClosure(a=ka.id, b=kb.id, T=T, s=float(s), matches=len(m),
                       inliers=int(rp.n_inliers), points=int(inl.sum()),
                       reproj_px=float(np.median(err)), vlad_distance=vlad_distance,
                       pid_pairs=np.stack([ka.pids[ia[inl]], kb.pids[ib[inl]]], axis=1))


def find_loops(snapshot, cfg: MapConfig | None = None, vocab=None) -> LoopSearch:
    """Candidates by VLAD, then verification in VLAD order; at most one loop per later
    keyframe: its nearest candidate that verifies."""
    from vo.threads import one_blas_thread

    cfg = cfg or MapConfig()
    t0 = time.perf_counter()
    if len(snapshot.keyframes) < 2:
        return LoopSearch((), 0, (), 0.0)
    with one_blas_thread():     # small products: BLAS threads only hand off on a shared machine
        return _find_loops(snapshot, cfg, vocab, t0)


def _find_loops(snapshot, cfg: MapConfig, vocab, t0: float) -> LoopSearch:
    ts = [kf.timestamp for kf in snapshot.keyframes]
    if max(ts) - min(ts) < cfg.loop_min_separation_s:
        # no keyframe pair is far enough apart in time to be a candidate: skip the vocabulary
        return LoopSearch((), 0, (), time.perf_counter() - t0)
    _, V = keyframe_vlads(snapshot, vocab, max_total=cfg.loop_vocab_samples)
    cands = loop_candidates(snapshot, V, cfg)       # per later keyframe, nearest first
    found: dict[int, LoopClosure] = {}
    rejected = []
    verified = 0
    for a, b, dist in cands:
        if b in found:          # the nearest candidate that verifies is the loop (ORB-SLAM too)
            continue
        verified += 1
        r = verify_loop(snapshot, a, b, cfg, dist)
        if isinstance(r, str):
            rejected.append((snapshot.keyframes[a].id, snapshot.keyframes[b].id, r))
        else:
            found[b] = r
    loops = tuple(found[b] for b in sorted(found))
    return LoopSearch(loops, verified, tuple(rejected), time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# scoring against ground truth (rendered recordings: groundtruth/revisits.csv)

@dataclass(frozen=True)
class LoopScore:
    revisit_keyframes: int        # keyframes whose frame is a ground-truth revisit
    found: int                    # ... of them with an accepted, correct loop
    false_loops: int              # accepted loops whose relative pose contradicts the truth
    loops: int
    rot_err_deg: np.ndarray       # per accepted loop: rotation error against the truth
    trans_err_m: np.ndarray       # per accepted loop: translation error (local VO scale -> m)
    gt_distance_m: np.ndarray     # per accepted loop: distance of the two cameras

    @property
    def recall(self) -> float:
        return self.found / self.revisit_keyframes if self.revisit_keyframes else float("nan")


def score_loops(snapshot, loops: tuple[LoopClosure, ...], gt_poses: np.ndarray,
                revisit_frames: np.ndarray, max_rot_deg: float = 5.0, max_trans_m: float = 0.5,
                max_trans_rel: float = 0.3) -> LoopScore:
    """Recall of ground-truth revisits at keyframes and false loops. ``gt_poses``: one
    camera-to-world pose per trajectory row; ``revisit_frames``: rows that revisit an earlier
    place. A loop is false when its relative rotation is off by more than ``max_rot_deg`` or its
    translation (VO units turned into metres by the local ground-truth / VO distance ratio over
    +-3 keyframes) by more than ``max(max_trans_m, max_trans_rel * distance)``."""
    kfs = snapshot.keyframes
    pos = {kf.id: n for n, kf in enumerate(kfs)}
    P = np.array([kf.T_wc[:3, 3] for kf in kfs])
    G = np.asarray(gt_poses)
    rot, tra, dist, bad = [], [], [], set()
    for lc in loops:
        a, b = pos[lc.a], pos[lc.b]
        Ga, Gb = G[kfs[a].frame], G[kfs[b].frame]
        Rg = Ga[:3, :3].T @ Gb[:3, :3]
        tg = Ga[:3, :3].T @ (Gb[:3, 3] - Ga[:3, 3])
        lo, hi = max(a - 3, 0), min(a + 3, len(kfs) - 1)
        vo_d = float(np.linalg.norm(P[hi] - P[lo]))
        scale = float(np.linalg.norm(G[kfs[hi].frame, :3, 3] - G[kfs[lo].frame, :3, 3])
                      ) / max(vo_d, 1e-12)
        D = Rg.T @ lc.T[:3, :3]
        r = float(np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))))
        e = float(np.linalg.norm(lc.T[:3, 3] * scale - tg))
        d = float(np.linalg.norm(tg))
        rot.append(r)
        tra.append(e)
        dist.append(d)
        if r > max_rot_deg or e > max(max_trans_m, max_trans_rel * d):
            bad.add(lc.b)
    rev = set(int(f) for f in np.asarray(revisit_frames).ravel())
    rev_kf = [kf.id for kf in kfs if kf.frame in rev]
    good = {lc.b for lc in loops} - bad
    return LoopScore(revisit_keyframes=len(rev_kf), found=sum(k in good for k in rev_kf),
                     false_loops=len(bad), loops=len(loops), rot_err_deg=np.array(rot),
                     trans_err_m=np.array(tra), gt_distance_m=np.array(dist))

"""Offline reconstruction (``kartvo odometry SOURCE --offline``): after loop closure, a global
bundle adjustment over all keyframes and map points on GTSAM.

1. Points follow their reference keyframe (the first that observes them) through the pose
   graph's Sim(3) correction (what ORB-SLAM does after a loop), so the BA starts from the
   loop-closed map.
2. Map points that a verified loop matched (the Sim(3) inliers of mapping.loops) are merged: the
   second lap's points become the first lap's, which is what ties the laps together in the BA.
3. Keyframes are Pose3 and points Point3 in one world unit; every observation is a projection
   factor with a Huber kernel on the pixel error; the first keyframe is fixed (LM's damping takes
   the monocular scale gauge). One robust pass, the observations beyond ``ba_outlier_px`` are
   dropped, a second pass.
4. Every frame is re-attached to its adjusted keyframe (its offset scaled by the keyframe's
   Sim(3) scale from the pose graph).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mapping import MapError
from mapping.config import MapConfig


@dataclass(frozen=True)
class BundleResult:
    poses: np.ndarray            # (rows, 4, 4) every trajectory row, camera-to-world
    kf_poses: np.ndarray         # (K, 4, 4) adjusted keyframes
    points: np.ndarray           # (P, 3) adjusted points (merged ids)
    point_ids: np.ndarray        # (P,) map-point id of each
    n_obs: int
    n_merged: int
    rms_px_before: float
    rms_px_after: float
    iterations: int
    seconds: float

    def summary(self) -> str:
        return (f"global bundle adjustment: {len(self.kf_poses)} keyframes, {len(self.points)} "
                f"points ({self.n_merged} merged by loops), {self.n_obs} observations; RMS "
                f"reprojection {self.rms_px_before:.2f} -> {self.rms_px_after:.2f} px in "
                f"{self.iterations} iterations, {self.seconds:.1f} s")


def _union_find(n_ids: int, pairs: np.ndarray) -> np.ndarray:
    """Representative id of every map-point id after merging ``pairs`` (smaller id wins)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(pairs) == 0:
        return np.arange(n_ids)
    a = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_ids, n_ids))
    _, lab = connected_components(a, directed=False)
    rep = np.full(lab.max() + 1, n_ids)
    np.minimum.at(rep, lab, np.arange(n_ids))
    return rep[lab]


def _observations(snapshot, rep: np.ndarray, min_obs: int):
    """(kf index, merged point id, pixel) of every live observation, points seen >= min_obs."""
    ks, ps, uv = [], [], []
    for n, kf in enumerate(snapshot.keyframes):
        ok = kf.pids >= 0
        ok[ok] = snapshot.point_alive[kf.pids[ok]]
        ks.append(np.full(int(ok.sum()), n))
        ps.append(rep[kf.pids[ok]])
        uv.append(kf.xy[ok])
    k, p, x = np.concatenate(ks), np.concatenate(ps), np.concatenate(uv)
    # one observation per (keyframe, merged point): merging can map two features to one point
    _, first = np.unique(k.astype(np.int64) * (len(rep) + 1) + p, return_index=True)
    k, p, x = k[first], p[first], x[first]
    counts = np.bincount(p, minlength=len(rep))
    keep = counts[p] >= min_obs
    return k[keep], p[keep], x[keep]


def _project(T_wc: np.ndarray, X: np.ndarray, K: np.ndarray) -> np.ndarray:
    R, t = T_wc[..., :3, :3], T_wc[..., :3, 3]
    Pc = np.einsum("nji,nj->ni", R, X - t)
    z = np.where(np.abs(Pc[:, 2]) < 1e-9, 1e-9, Pc[:, 2])
    return np.stack([K[0, 0] * Pc[:, 0] / z + K[0, 2], K[1, 1] * Pc[:, 1] / z + K[1, 2]], 1)


def offline_vo_config(vo_cfg, width: int, cfg: MapConfig | None = None,
                      user_keys: frozenset[str] | set[str] = frozenset()):
    """The VOConfig ``--offline`` runs: ``vo_cfg`` with ``MapConfig.offline_n_features`` and a
    detect scale of ``offline_detect_width / width`` (SIFT / RootSIFT only), except for the keys
    in ``user_keys`` (what the user set: theirs stand)."""
    from dataclasses import replace

    cfg = cfg or MapConfig()
    if vo_cfg.features not in ("sift", "rootsift"):
        return vo_cfg
    over: dict = {}
    if cfg.offline_n_features is not None and "n_features" not in user_keys:
        over["n_features"] = int(cfg.offline_n_features)
    if cfg.offline_detect_width is not None and "detect_scale" not in user_keys:
        over["detect_scale"] = float(min(1.0, max(0.2, cfg.offline_detect_width /
                                                  max(int(width), 1))))
    return replace(vo_cfg, **over) if over else vo_cfg


def global_bundle_adjustment(snapshot, closed, cfg: MapConfig | None = None) -> BundleResult:
    """Bundle-adjust ``snapshot``'s keyframes and points starting from the loop-closed
    ``closed`` (:class:`mapping.closure.ClosedRun`)."""
    import gtsam
    from gtsam.symbol_shorthand import X

    from mapping.closure import attach_frames

    cfg = cfg or MapConfig()
    t0 = time.perf_counter()
    kfs = snapshot.keyframes
    nk = len(kfs)
    if nk < 2:
        raise MapError("a bundle adjustment needs at least two keyframes")
    Kmat = snapshot.camera.K
    kf_new = closed.result.poses                 # rigid part of the optimised Sim(3)
    s_new = closed.result.scales
    # 1. points through their reference keyframe's correction
    n_ids = len(snapshot.points)
    ref = np.full(n_ids, -1)
    for n in range(nk - 1, -1, -1):
        kf = kfs[n]
        ok = kf.pids >= 0
        ref[kf.pids[ok]] = n
    pts = snapshot.points.copy()
    has = ref >= 0
    for n in np.unique(ref[has]):
        sel = np.flatnonzero(ref == n)
        T_cw = np.linalg.inv(kfs[n].T_wc)
        Pc = pts[sel] @ T_cw[:3, :3].T + T_cw[:3, 3]
        pts[sel] = s_new[n] * Pc @ kf_new[n, :3, :3].T + kf_new[n, :3, 3]
    # 2. merge points matched by loops (only loops the pose graph kept)
    kept = ~closed.result.loops.rejected
    pairs = [lc.pid_pairs for lc, k in zip(closed.loops, kept, strict=True) if k]
    pairs = np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), np.int64)
    rep = _union_find(n_ids, pairs)
    n_merged = int((rep != np.arange(n_ids)).sum())
    kk, pp, uv = _observations(snapshot, rep, cfg.ba_min_obs)
    if len(kk) == 0:
        raise MapError("no map point is seen by two keyframes: nothing to adjust")
    uniq = np.unique(pp)
    # 3. the factor graph
    cal = gtsam.Cal3_S2(Kmat[0, 0], Kmat[1, 1], 0.0, Kmat[0, 2], Kmat[1, 2])
    if len(snapshot.points) >= 2 ** 53:
        raise MapError("too many map points for the bundle adjustment's keys")
    pix = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(cfg.ba_huber_px),
        gtsam.noiseModel.Isotropic.Sigma(2, 1.0))
    rms0 = float(np.sqrt(np.mean(np.sum((_project(kf_new[kk], pts[pp], Kmat) - uv) ** 2, 1))))

    def solve(sel: np.ndarray, init_poses: np.ndarray, init_pts: np.ndarray, max_it: int):
        # points are keyed by their id (small integers; one C++ call inserts a keyframe's
        # projection factors, which takes keys as doubles, exact below 2^53), keyframes X(n)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(init_poses[0]),
                                         gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        ks, ps, xy = kk[sel], pp[sel], uv[sel]
        order = np.argsort(ks, kind="stable")
        ks, ps, xy = ks[order], ps[order], xy[order]
        starts = np.searchsorted(ks, np.arange(nk + 1))
        for n in range(nk):
            lo, hi = starts[n], starts[n + 1]
            if hi > lo:
                gtsam.utilities.insertProjectionFactors(
                    graph, X(n), ps[lo:hi].astype(np.float64), np.ascontiguousarray(xy[lo:hi].T),
                    pix, cal)
        vals = gtsam.Values()
        for n in range(nk):
            vals.insert(X(n), gtsam.Pose3(init_poses[n]))
        live = np.unique(ps)
        for p_, q_ in zip(live.tolist(), init_pts[live], strict=True):
            vals.insert(p_, q_)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_it)
        params.setRelativeErrorTol(1e-4)
        params.setOrderingType(cfg.ba_ordering)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, vals, params)
        out = opt.optimize()
        P = np.tile(np.eye(4), (nk, 1, 1))
        m = np.asarray(gtsam.utilities.extractPose3(out)).reshape(nk, 4, 3)
        P[:, :3, :3], P[:, :3, 3] = m[:, :3, :], m[:, 3, :]
        Q = init_pts.copy()
        Q[live] = np.asarray(gtsam.utilities.extractPoint3(out)).reshape(-1, 3)
        return P, Q, int(opt.iterations())

    # observations the loop-closed map already explains badly (points that merged wrongly or
    # were triangulated badly) are left out from the start: a Huber kernel bounds each one's
    # pull, but hundreds of them still bend a weakly constrained monocular map
    err0 = np.linalg.norm(_project(kf_new[kk], pts[pp], Kmat) - uv, axis=1)
    sel = err0 < 2 * cfg.ba_outlier_px
    if np.bincount(kk[sel], minlength=nk).min() < 3:
        sel = np.ones(len(kk), dtype=bool)
    P1, Q1, it1 = solve(sel, kf_new, pts, cfg.ba_first_pass_iterations)
    err = np.linalg.norm(_project(P1[kk], Q1[pp], Kmat) - uv, axis=1)
    sel = err < cfg.ba_outlier_px
    if np.bincount(kk[sel], minlength=nk).min() < 3:
        sel = np.ones(len(kk), dtype=bool)      # a keyframe would lose all its points: keep all
    P2, Q2, it2 = solve(sel, P1, Q1, cfg.ba_max_nfev)
    err2 = np.linalg.norm(_project(P2[kk[sel]], Q2[pp[sel]], Kmat) - uv[sel], axis=1)
    rows = attach_frames(snapshot, closed.kf_ids, P2, s_new)
    return BundleResult(poses=rows, kf_poses=P2, points=Q2[uniq], point_ids=uniq,
                        n_obs=int(sel.sum()), n_merged=n_merged, rms_px_before=rms0,
                        rms_px_after=float(np.sqrt(np.mean(err2 ** 2))),
                        iterations=it1 + it2, seconds=time.perf_counter() - t0)

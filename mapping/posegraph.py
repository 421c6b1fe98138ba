"""Pose graphs on GTSAM: odometry and loop factors between keyframe poses, robust kernels on the
loops, batch Levenberg-Marquardt (or GNC) and incremental ISAM2.

A graph is plain data (:class:`PoseGraph`, numpy arrays); :func:`optimise` turns it into a GTSAM
factor graph in the few visible steps of GTSAM's own examples — keys, noise models, factors,
initial values, optimiser — and reports, per loop, its residual and kernel weight.

Vertices are camera-to-world poses. Monocular graphs (``sim3=True``) give every vertex a scale as
well (``Similarity3``: a point x in the keyframe's own, drifting units sits at ``s R x + t`` in the
world), because monocular VO drifts in scale; graphs with known scale use ``Pose3``. Edge
measurements are ``inv(X_i) @ X_j`` — the rigid part ``T`` (rotation, translation in vertex i's
units) and the scale ratio ``s = s_j / s_i``. Information matrices are in GTSAM's tangent order:
rotation (3), translation (3), then log-scale (1) for Sim(3).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mapping import MapError
from mapping.config import MapConfig


def _sim3_dim(sim3: bool) -> int:
    return 7 if sim3 else 6


@dataclass(frozen=True)
class PoseGraph:
    ids: np.ndarray          # (N,) int64 vertex ids (unique)
    poses: np.ndarray        # (N, 4, 4) initial camera-to-world poses (rigid)
    scales: np.ndarray       # (N,) initial vertex scales (all 1 for SE(3) graphs)
    edge_i: np.ndarray       # (E,) vertex index (row in ids) of each edge's first end
    edge_j: np.ndarray       # (E,) second end
    edge_T: np.ndarray       # (E, 4, 4) measured rigid part of inv(X_i) @ X_j
    edge_s: np.ndarray       # (E,) measured scale ratio s_j / s_i (1 for SE(3))
    edge_info: np.ndarray    # (E, d, d) information, d = 6 (SE(3)) or 7 (Sim(3))
    edge_loop: np.ndarray    # (E,) True for loop edges (robust kernel), False for odometry
    sim3: bool = False
    # optional position priors (a geo-tagged map's positions): vertex index, world xyz, sigma
    prior_i: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    prior_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        validate(self)

    @property
    def n_loops(self) -> int:
        return int(self.edge_loop.sum())

    @property
    def loop_index(self) -> np.ndarray:
        """Edge indices of the loop edges, in edge order."""
        return np.flatnonzero(self.edge_loop)


def validate(g: PoseGraph, path: str | None = None) -> None:
    """Raise :class:`MapError` for anything GTSAM would choke on or silently mis-solve."""
    n = len(g.ids)
    d = _sim3_dim(g.sim3)
    if n == 0:
        raise MapError("the graph has no vertices", path)
    if g.poses.shape != (n, 4, 4) or g.scales.shape != (n,):
        raise MapError(f"vertex arrays disagree: {n} ids, poses {g.poses.shape}, scales "
                       f"{g.scales.shape}", path)
    if len(np.unique(g.ids)) != n:
        raise MapError("duplicate vertex ids", path)
    e = len(g.edge_i)
    for name, arr, shape in (("edge_j", g.edge_j, (e,)), ("edge_T", g.edge_T, (e, 4, 4)),
                             ("edge_s", g.edge_s, (e,)), ("edge_info", g.edge_info, (e, d, d)),
                             ("edge_loop", g.edge_loop, (e,))):
        if arr.shape != shape:
            raise MapError(f"{name} has shape {arr.shape}, expected {shape}", path)
    for name, arr in (("vertex pose", g.poses), ("vertex scale", g.scales),
                      ("edge measurement", g.edge_T), ("edge scale", g.edge_s),
                      ("edge information", g.edge_info)):
        flat = arr.reshape(len(arr), int(np.prod(arr.shape[1:], dtype=np.int64)))
        bad = ~np.isfinite(flat).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            what = f"vertex {int(g.ids[k])}" if name.startswith("vertex") else \
                f"edge {_edge_name(g, k)}"
            raise MapError(f"{name} of {what} is not finite (NaN or inf)", path)
    if (g.scales <= 0).any() or (g.edge_s <= 0).any():
        raise MapError("scales must be positive", path)
    if e and (g.edge_i.min() < 0 or g.edge_j.min() < 0 or g.edge_i.max() >= n
              or g.edge_j.max() >= n):
        raise MapError("an edge refers to a vertex that does not exist", path)
    if e:
        if (g.edge_i == g.edge_j).any():
            k = int(np.flatnonzero(g.edge_i == g.edge_j)[0])
            raise MapError(f"edge {_edge_name(g, k)} joins a vertex to itself", path)
        sym = np.abs(g.edge_info - np.swapaxes(g.edge_info, 1, 2)).max(axis=(1, 2))
        scale = np.abs(g.edge_info).max(axis=(1, 2))
        asym = sym > 1e-6 * np.maximum(scale, 1e-300)
        if asym.any():
            k = int(np.flatnonzero(asym)[0])
            raise MapError(f"information matrix of edge {_edge_name(g, k)} is not symmetric", path)
        eig_min = np.linalg.eigvalsh(g.edge_info)[:, 0]
        npd = eig_min <= 1e-12 * np.maximum(scale, 1e-300)
        if npd.any():
            k = int(np.flatnonzero(npd)[0])
            raise MapError(f"information matrix of edge {_edge_name(g, k)} is not positive "
                           f"definite (smallest eigenvalue {eig_min[k]:.3g})", path)
    k = len(g.prior_i)
    if g.prior_xyz.shape != (k, 3) or g.prior_sigma.shape != (k,):
        raise MapError(f"position priors disagree: {k} vertices, xyz {g.prior_xyz.shape}, "
                       f"sigma {g.prior_sigma.shape}", path)
    if k and (g.prior_i.min() < 0 or g.prior_i.max() >= n):
        raise MapError("a position prior refers to a vertex that does not exist", path)
    if k and not (np.isfinite(g.prior_xyz).all() and np.isfinite(g.prior_sigma).all()
                  and (g.prior_sigma > 0).all()):
        raise MapError("position priors must be finite with positive sigmas", path)
    ncomp, labels = _components(n, g.edge_i, g.edge_j)
    if ncomp > 1:
        sizes = np.bincount(labels)
        other = int(np.flatnonzero(labels != labels[0])[0])
        raise MapError(f"the graph has {ncomp} disconnected components (sizes "
                       f"{', '.join(str(int(s)) for s in sorted(sizes, reverse=True)[:5])}); "
                       f"vertex {int(g.ids[other])} is not connected to vertex {int(g.ids[0])}",
                       path)


def _edge_name(g: PoseGraph, k: int) -> str:
    n = len(g.ids)
    i, j = int(g.edge_i[k]), int(g.edge_j[k])
    a = str(int(g.ids[i])) if 0 <= i < n else f"#{i}"
    b = str(int(g.ids[j])) if 0 <= j < n else f"#{j}"
    return f"{a}-{b}"


def _components(n: int, i: np.ndarray, j: np.ndarray) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return connected_components(a, directed=False)


# ---------------------------------------------------------------------------------------------
# building graphs from trajectories

def relative(Ta: np.ndarray, Tb: np.ndarray, sa: float = 1.0, sb: float = 1.0,
             ) -> tuple[np.ndarray, float]:
    """Rigid part and scale ratio of ``inv(X_a) @ X_b`` for X = (pose, scale)."""
    Ra, ta = Ta[:3, :3], Ta[:3, 3]
    T = np.eye(4)
    T[:3, :3] = Ra.T @ Tb[:3, :3]
    T[:3, 3] = Ra.T @ (Tb[:3, 3] - ta) / sa
    return T, sb / sa


def information(sigma_rot_rad: float, sigma_trans: float, sigma_log_scale: float | None,
                ) -> np.ndarray:
    """Diagonal information in GTSAM's tangent order (rotation, translation, [log-scale])."""
    s = [sigma_rot_rad] * 3 + [sigma_trans] * 3
    if sigma_log_scale is not None:
        s.append(sigma_log_scale)
    return np.diag(1.0 / np.square(s))


def chain_graph(poses: np.ndarray, loops: np.ndarray | None = None,
                loop_T: np.ndarray | None = None, loop_s: np.ndarray | None = None,
                sim3: bool = False, cfg: MapConfig | None = None,
                ids: np.ndarray | None = None, odom_info: np.ndarray | None = None,
                loop_info: np.ndarray | None = None) -> PoseGraph:
    """A graph whose odometry edges are the relative motions of consecutive ``poses`` (the
    initial values too) plus loop edges ``loops`` (K×2 vertex indices) measuring ``loop_T``
    (K×4×4) and ``loop_s`` (K,)."""
    cfg = cfg or MapConfig()
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    d = _sim3_dim(sim3)
    if odom_info is None:
        odom_info = information(np.deg2rad(cfg.odom_sigma_rot_deg), cfg.odom_sigma_trans,
                                cfg.odom_sigma_log_scale if sim3 else None)
    if loop_info is None:
        loop_info = odom_info / cfg.loop_sigma_factor ** 2
    Ri = poses[:-1, :3, :3]
    rel = np.tile(np.eye(4), (max(n - 1, 0), 1, 1))
    rel[:, :3, :3] = np.swapaxes(Ri, 1, 2) @ poses[1:, :3, :3]
    rel[:, :3, 3] = np.einsum("nji,nj->ni", Ri, poses[1:, :3, 3] - poses[:-1, :3, 3])
    ei = [np.arange(n - 1)]
    ej = [np.arange(1, n)]
    eT = [rel]
    es = [np.ones(n - 1)]
    einfo = [np.broadcast_to(odom_info, (n - 1, d, d))]
    eloop = [np.zeros(n - 1, dtype=bool)]
    if loops is not None and len(loops):
        loops = np.asarray(loops, dtype=np.int64).reshape(-1, 2)
        k = len(loops)
        ei.append(loops[:, 0])
        ej.append(loops[:, 1])
        eT.append(np.asarray(loop_T, dtype=np.float64).reshape(k, 4, 4))
        es.append(np.ones(k) if loop_s is None else np.asarray(loop_s, dtype=np.float64))
        li = np.asarray(loop_info, dtype=np.float64)
        einfo.append(np.broadcast_to(li, (k, d, d)) if li.ndim == 2 else li)
        eloop.append(np.ones(k, dtype=bool))
    return PoseGraph(ids=np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids),
                     poses=poses, scales=np.ones(n), edge_i=np.concatenate(ei),
                     edge_j=np.concatenate(ej), edge_T=np.concatenate(eT),
                     edge_s=np.concatenate(es), edge_info=np.ascontiguousarray(
                         np.concatenate(einfo)), edge_loop=np.concatenate(eloop), sim3=sim3)


# ---------------------------------------------------------------------------------------------
# GTSAM conversion

def _gtsam():
    import gtsam

    return gtsam


def to_gtsam_value(T: np.ndarray, s: float, sim3: bool, checked: bool = False):
    """A GTSAM Pose3, or a Similarity3 whose normalised matrix is ``[s R, t; 0, 1]``.
    ``checked``: the rotation is already orthonormal (see :func:`orthonormalised`)."""
    gtsam = _gtsam()
    if not checked:
        T = orthonormalised(T[None])[0]
    if not sim3:
        return gtsam.Pose3(np.asarray(T, dtype=np.float64))
    R = gtsam.Rot3(T[:3, :3])
    # gtsam.Similarity3(R, t', s).matrix() = [R t'; 0 1/s] ~ [sR, s t'; 0 1]
    return gtsam.Similarity3(R, np.asarray(T[:3, 3], dtype=np.float64) / s, float(s))


def from_gtsam_value(v, sim3: bool) -> tuple[np.ndarray, float]:
    T = np.eye(4)
    if not sim3:
        m = v.matrix()
        return m, 1.0
    s = float(v.scale())
    T[:3, :3] = v.rotation().matrix()
    T[:3, 3] = np.asarray(v.translation()) * s
    return T, s


def orthonormalised(T: np.ndarray) -> np.ndarray:
    """Copies of the (N, 4, 4) poses with the nearest rotation matrices (file round-off)."""
    T = np.array(T, dtype=np.float64)
    u, _, vt = np.linalg.svd(T[:, :3, :3])
    flip = np.linalg.det(u @ vt) < 0
    u[flip, :, -1] *= -1
    T[:, :3, :3] = u @ vt
    return T


def _noise(info: np.ndarray, cache: dict | None = None):
    if cache is not None:
        key = info.tobytes()
        hit = cache.get(key)
        if hit is None:
            hit = cache[key] = _noise(info)
        return hit
    gtsam = _gtsam()
    if np.count_nonzero(info - np.diag(np.diag(info))) == 0:
        return gtsam.noiseModel.Diagonal.Precisions(np.diag(info).copy())
    return gtsam.noiseModel.Gaussian.Information(np.array(info))


def _robust(base, kind: str, k: float):
    gtsam = _gtsam()
    if kind == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), base)
    if kind == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base)
    return base


def _between(i: int, j: int, T: np.ndarray, s: float, noise, sim3: bool, checked: bool = False):
    gtsam = _gtsam()
    z = to_gtsam_value(T, s, sim3, checked)
    if sim3:
        return gtsam.BetweenFactorSimilarity3(i, j, z, noise)
    return gtsam.BetweenFactorPose3(i, j, z, noise)


def _prior(i: int, T: np.ndarray, s: float, sim3: bool, sigma: float = 1e-6):
    """A prior holding vertex ``i`` at (T, s) with isotropic ``sigma``."""
    gtsam = _gtsam()
    noise = gtsam.noiseModel.Isotropic.Sigma(_sim3_dim(sim3), sigma)
    if sim3:
        return gtsam.PriorFactorSimilarity3(i, to_gtsam_value(T, s, True), noise)
    return gtsam.PriorFactorPose3(i, to_gtsam_value(T, s, False), noise)


def _values(g: PoseGraph, poses: np.ndarray | None = None, scales: np.ndarray | None = None):
    gtsam = _gtsam()
    poses = orthonormalised(g.poses if poses is None else poses)
    scales = g.scales if scales is None else scales
    vals = gtsam.Values()
    if g.sim3:
        ts = poses[:, :3, 3] / scales[:, None]
        for k in range(len(g.ids)):
            vals.insert(k, gtsam.Similarity3(gtsam.Rot3(poses[k, :3, :3]), ts[k],
                                             float(scales[k])))
    else:
        for k in range(len(g.ids)):
            vals.insert(k, gtsam.Pose3(poses[k]))
    return vals


def build_factor_graph(g: PoseGraph, robust: str, k: float, keep: np.ndarray | None = None):
    """The GTSAM graph: a prior fixing vertex 0 (the gauge: pose, and scale for Sim(3)), Gaussian
    odometry factors, loop factors with the robust kernel ``robust`` ("none" and "gnc": plain
    Gaussian; GNC reweights them itself)."""
    gtsam = _gtsam()
    graph = gtsam.NonlinearFactorGraph()
    # gauge: vertex 0 fixed; with three or more position priors they fix it instead (the prior
    # on vertex 0 is then loose, kept only so the first factor is always this one)
    sigma0 = 1e3 if len(g.prior_i) >= 3 else 1e-6
    graph.add(_prior(0, g.poses[0], float(g.scales[0]), g.sim3, sigma0))
    meas = orthonormalised(g.edge_T)
    # one noise model per distinct information matrix (keyframe graphs have a few dozen, the
    # synthetic ones two): the edges' noise index into that list
    d = _sim3_dim(g.sim3)
    index: dict[bytes, int] = {}
    inv = [index.setdefault(m.tobytes(), len(index)) for m in g.edge_info]
    models = [_noise(np.frombuffer(b).reshape(d, d)) for b in index]
    robust_models = [_robust(m, robust, k) for m in models] \
        if robust in ("cauchy", "huber") else models
    ii, jj, loop = g.edge_i.tolist(), g.edge_j.tolist(), g.edge_loop.tolist()
    edges = range(len(ii)) if keep is None else np.flatnonzero(keep).tolist()
    if g.sim3:
        ts = meas[:, :3, 3] / g.edge_s[:, None]
        scale = g.edge_s.tolist()
        between = gtsam.BetweenFactorSimilarity3
        for e in edges:
            z = gtsam.Similarity3(gtsam.Rot3(meas[e, :3, :3]), ts[e], scale[e])
            graph.add(between(ii[e], jj[e], z, (robust_models if loop[e] else models)[inv[e]]))
    else:
        between = gtsam.BetweenFactorPose3
        for e in edges:
            graph.add(between(ii[e], jj[e], gtsam.Pose3(meas[e]),
                              (robust_models if loop[e] else models)[inv[e]]))
    for v, xyz, sig in zip(g.prior_i, g.prior_xyz, g.prior_sigma, strict=True):
        graph.add(position_prior(int(v), xyz, float(sig), g.sim3))
    return graph


def position_prior(key: int, xyz: np.ndarray, sigma: float, sim3: bool):
    """A prior on a vertex's world position: GTSAM's GPSFactor for Pose3; for Similarity3 (no
    such factor in GTSAM) a CustomFactor on ``s * t`` with a numerical Jacobian (7 retractions:
    priors are few, so their cost does not matter)."""
    gtsam = _gtsam()
    noise = gtsam.noiseModel.Isotropic.Sigma(3, sigma)
    xyz = np.asarray(xyz, dtype=np.float64)
    if not sim3:
        return gtsam.GPSFactor(key, xyz, noise)

    def position(X) -> np.ndarray:
        return np.asarray(X.translation()) * X.scale()

    def error(this, values, H):
        X = values.atSimilarity3(this.keys()[0])
        e = position(X) - xyz
        if H is not None:
            eps = 1e-6
            J = np.zeros((3, 7))
            for d in range(7):
                step = np.zeros(7)
                step[d] = eps
                J[:, d] = (position(X.retract(step)) - position(X.retract(-step))) / (2 * eps)
            H[0] = J
        return e

    return gtsam.CustomFactor(noise, [key], error)


# ---------------------------------------------------------------------------------------------
# results

@dataclass(frozen=True)
class LoopReport:
    edge: np.ndarray          # (K,) edge index of each loop
    i: np.ndarray             # (K,) vertex ids
    j: np.ndarray
    residual_before: np.ndarray   # (K,) whitened residual norm (sigmas) at the initial values
    residual_after: np.ndarray    # (K,) ... at the solution
    rot_err_deg: np.ndarray       # (K,) rotation disagreement at the solution
    trans_err: np.ndarray         # (K,) translation disagreement at the solution (i's units)
    weight: np.ndarray            # (K,) final robust weight in [0, 1] (1 = fully trusted)
    downweighted: np.ndarray      # (K,) bool: weight below MapConfig.downweight_below
    rejected: np.ndarray          # (K,) bool: dropped before the final pass (weight reported 0)

    @property
    def n_downweighted(self) -> int:
        return int(self.downweighted.sum())


@dataclass(frozen=True)
class PoseGraphResult:
    poses: np.ndarray         # (N, 4, 4) optimised camera-to-world poses
    scales: np.ndarray        # (N,) optimised vertex scales (1 for SE(3))
    loops: LoopReport
    error_before: float       # total (robust) graph error at the initial values
    error_after: float
    iterations: int
    seconds: float            # wall time of the optimisation
    cpu_seconds: float        # CPU time of this process (the machine may be shared)
    method: str
    kernel: str
    extra: dict = field(default_factory=dict)

    def summary(self) -> str:
        lr = self.loops
        return (f"pose graph ({self.method}, {self.kernel}): {len(self.poses)} vertices, "
                f"{len(lr.edge)} loops, {lr.n_downweighted} down-weighted "
                f"({int(lr.rejected.sum())} rejected); error "
                f"{self.error_before:.4g} -> {self.error_after:.4g} in {self.iterations} "
                f"iterations, {self.seconds:.2f} s")


def _whiteners(g: PoseGraph, edges: np.ndarray) -> np.ndarray:
    """(K, d, d) ``L^T`` with ``L L^T`` each edge's information: ``|L^T e|`` is the whitened
    residual norm (sigmas)."""
    if len(edges) == 0:
        d = _sim3_dim(g.sim3)
        return np.zeros((0, d, d))
    return np.swapaxes(np.linalg.cholesky(g.edge_info[edges]), 1, 2)


def _loop_factors(g: PoseGraph, edges: np.ndarray) -> list:
    """Plain Gaussian between-factors of ``edges`` (to evaluate residuals where no factor graph
    holds them, e.g. after ISAM2)."""
    meas = orthonormalised(g.edge_T[edges])
    return [_between(int(g.edge_i[e]), int(g.edge_j[e]), meas[n], float(g.edge_s[e]),
                     _noise(g.edge_info[e]), g.sim3, checked=True)
            for n, e in enumerate(edges)]


def _factor_residuals(factors: list, values, whiten: np.ndarray) -> np.ndarray:
    """Whitened residual norm of each between-factor at ``values``: the factor's own error
    (``Logmap(inv(Z) inv(X_i) X_j)``, what the optimiser and its kernel see), one C++ call each."""
    if not factors:
        return np.zeros(0)
    err = np.array([f.unwhitenedError(values) for f in factors])
    return np.linalg.norm(np.einsum("kij,kj->ki", whiten, err), axis=1)


def _loop_geometry(g: PoseGraph, poses: np.ndarray, scales: np.ndarray, edges: np.ndarray,
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (deg) and translation error (vertex i's units) of ``edges`` at the
    poses."""
    n = len(edges)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    i, j = g.edge_i[edges], g.edge_j[edges]
    Ri = np.swapaxes(poses[i, :3, :3], 1, 2)
    Rij = Ri @ poses[j, :3, :3]
    tij = np.einsum("nij,nj->ni", Ri, poses[j, :3, 3] - poses[i, :3, 3]) / scales[i, None]
    Z = g.edge_T[edges, :3, :3]
    D = np.swapaxes(Z, 1, 2) @ Rij
    rot = np.rad2deg(np.arccos(np.clip((np.trace(D, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    tr = np.linalg.norm(tij - g.edge_T[edges, :3, 3], axis=1)
    return rot, tr


def _kernel_weight(r: np.ndarray, kind: str, k: float) -> np.ndarray:
    if kind == "cauchy":
        return k * k / (k * k + r * r)
    if kind == "huber":
        return np.where(r <= k, 1.0, k / np.maximum(r, 1e-300))
    return np.ones_like(r)


def optimise(g: PoseGraph, cfg: MapConfig | None = None, method: str = "lm",
             robust: str | None = None) -> PoseGraphResult:
    """Optimise ``g``: ``method`` "lm" (batch Levenberg-Marquardt), "gnc" (graduated
    non-convexity over the loops, odometry known inliers) or "isam2" (incremental, vertex by
    vertex as a live run would add them). ``robust`` overrides ``cfg.robust``."""
    gtsam = _gtsam()
    cfg = cfg or MapConfig()
    kind = cfg.robust if robust is None else robust
    if method == "gnc":
        kind = "gnc"
    if kind not in ("cauchy", "huber", "none", "gnc"):
        raise MapError(f"unknown robust kernel {kind!r}")
    if method not in ("lm", "gnc", "isam2"):
        raise MapError(f"unknown optimiser {method!r} (lm, gnc, isam2)")
    k = cfg.cauchy_k(_sim3_dim(g.sim3))
    loops = g.loop_index
    if cfg.lm_ordering == "auto":
        from dataclasses import replace

        cfg = replace(cfg, lm_ordering="METIS" if len(loops) >= 0.1 * len(g.ids) else "COLAMD")
    whiten = _whiteners(g, loops)
    t0 = time.perf_counter()
    c0 = time.process_time()
    extra: dict = {}
    rejected = np.zeros(len(loops), dtype=bool)
    if method == "isam2":
        from mapping.incremental import run_isam2

        factors = _loop_factors(g, loops)
        r0 = _factor_residuals(factors, _values(g), whiten)
        values, iters, err0, err1 = run_isam2(g, kind, k)
    elif kind == "gnc":
        graph = build_factor_graph(g, "none", k)
        initial = _values(g)
        factors = [graph.at(int(e) + 1) for e in loops]
        r0 = _factor_residuals(factors, initial, whiten)
        params = gtsam.GncLMParams()
        # the prior (factor 0) and every odometry factor are known inliers; GNC judges loops
        params.setKnownInliers([0] + [int(e) + 1 for e in np.flatnonzero(~g.edge_loop)])
        params.setMaxIterations(cfg.lm_max_iterations)
        opt = gtsam.GncLMOptimizer(graph, initial, params)
        opt.setInlierCostThresholdsAtProbability(0.95)
        values = opt.optimize()
        w = np.asarray(opt.getWeights())
        extra["gnc_weights"] = w[loops + 1]
        err0, err1 = graph.error(initial), graph.error(values)
        iters = -1
    else:
        graph = build_factor_graph(g, kind, k)
        initial = _values(g)
        # factor 0 is the gauge prior, then one factor per edge in edge order
        factors = [graph.at(int(e) + 1) for e in loops]
        r0 = _factor_residuals(factors, initial, whiten)
        err0 = graph.error(initial)
        if cfg.reject_downweighted and kind in ("cauchy", "huber") and len(loops):
            values, iters, graph, rejected = _lm_rejecting(g, graph, initial, factors, whiten,
                                                           kind, k, cfg)
            if rejected.any():
                extra["rejected"] = rejected
        else:
            values, iters = _lm(graph, initial, cfg)
        err1 = graph.error(values)
    poses, scales = _read_values(g, values)
    r1 = _factor_residuals(factors, values, whiten)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    rot, tr = _loop_geometry(g, poses, scales, loops)
    if kind == "gnc":
        w = extra["gnc_weights"]
    else:
        w = _kernel_weight(r1, kind, k)
    extra.pop("rejected", None)
    w = np.where(rejected, 0.0, w)
    report = LoopReport(edge=loops, i=g.ids[g.edge_i[loops]], j=g.ids[g.edge_j[loops]],
                        residual_before=r0, residual_after=r1, rot_err_deg=rot, trans_err=tr,
                        weight=w, downweighted=w < cfg.downweight_below, rejected=rejected)
    return PoseGraphResult(poses=poses, scales=scales, loops=report, error_before=float(err0),
                           error_after=float(err1), iterations=iters, seconds=seconds,
                           cpu_seconds=cpu, method=method, kernel=kind, extra=extra)


def _lm_params(cfg: MapConfig, max_iterations: int | None = None):
    gtsam = _gtsam()
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max(int(cfg.lm_max_iterations if max_iterations is None
                                    else max_iterations), 1))
    params.setRelativeErrorTol(cfg.lm_relative_error_tol)
    params.setOrderingType(cfg.lm_ordering)
    return params


def _lm(graph, initial, cfg: MapConfig, max_iterations: int | None = None, stop=None):
    """Minimise ``graph`` from ``initial``: (values, iterations).

    With ``cfg.lm_gauss_newton_steps``, Gauss-Newton steps while each lowers the error (what LM
    does anyway once its damping has fallen to ~0, without building the damped system: 15-20 %
    less per iteration at 5 000 poses), and GTSAM's Levenberg-Marquardt from the last good values
    as soon as a step raises it. ``stop(values, error_before, error_after)`` may end the solve
    early after any iteration."""
    gtsam = _gtsam()
    budget = cfg.lm_max_iterations if max_iterations is None else int(max_iterations)
    values, done = initial, 0
    if cfg.lm_gauss_newton_steps:
        q = gtsam.GaussNewtonParams()
        q.setMaxIterations(max(budget, 1))
        q.setRelativeErrorTol(cfg.lm_relative_error_tol)
        q.setOrderingType(cfg.lm_ordering)
        opt = gtsam.GaussNewtonOptimizer(graph, initial, q)
        err = opt.error()
        while done < budget:
            before = gtsam.Values(opt.values())
            opt.iterate()
            done += 1
            new = opt.error()
            if not new <= err:
                if new - err <= cfg.lm_relative_error_tol * err:
                    return before, done          # converged: the last step gained nothing
                values = before                  # an overshoot: damped steps from here
                break
            if gtsam.checkConvergence(q, err, new) or (stop is not None
                                                       and stop(opt.values(), err, new)):
                return gtsam.Values(opt.values()), done
            err = new
        else:
            return gtsam.Values(opt.values()), done
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, _lm_params(cfg, budget - done))
    err = opt.error()
    params = _lm_params(cfg)
    while opt.iterations() < budget - done:
        opt.iterate()
        new = opt.error()
        if gtsam.checkConvergence(params, err, new) or (stop is not None
                                                        and stop(opt.values(), err, new)):
            break
        err = new
    # a copy: values() refers into the optimiser's state, which dies with it
    return gtsam.Values(opt.values()), done + int(opt.iterations())


class _GateSettled:
    """The rejection pass's stop rule: the set of loops outside their gate is the same after two
    iterations in a row, and the error fell by less than ``cfg.reject_settle_tol``."""

    def __init__(self, factors: list, whiten: np.ndarray, kind: str, k: float,
                 cfg: MapConfig) -> None:
        self.factors, self.whiten, self.kind, self.k, self.cfg = factors, whiten, kind, k, cfg
        self.bad: np.ndarray | None = None

    def outside(self, values) -> np.ndarray:
        r = _factor_residuals(self.factors, values, self.whiten)
        return _kernel_weight(r, self.kind, self.k) < self.cfg.downweight_below

    def __call__(self, values, err: float, new: float) -> bool:
        bad = self.outside(values)
        settled = (self.bad is not None and bool(bad.any()) and np.array_equal(bad, self.bad)
                   and err - new <= self.cfg.reject_settle_tol * err)
        self.bad = bad
        return settled


def _lm_rejecting(g: PoseGraph, graph, initial, factors: list, whiten: np.ndarray, kind: str,
                  k: float, cfg: MapConfig):
    """Robust solve, then without the loops the kernel left outside their gate, a second solve
    from there.

    The first solve only has to tell which loops fall outside their gate, so it stops as soon as
    :class:`_GateSettled` says that set has settled (or at convergence). The second, on the graph
    without those loops, runs to convergence from where the first stopped: the answer is the
    converged solution of the final graph either way."""
    gtsam = _gtsam()
    rule = _GateSettled(factors, whiten, kind, k, cfg)
    values, iters = _lm(graph, initial, cfg, stop=rule)
    bad = rule.outside(values)
    if not bad.any():
        if iters < cfg.lm_max_iterations:      # stopped by the rule's first check? converge
            values, it2 = _lm(graph, values, cfg, cfg.lm_max_iterations - iters)
            iters += it2
        return values, iters, graph, bad
    drop = {int(e) + 1 for e in g.loop_index[bad]}
    kept = gtsam.NonlinearFactorGraph()
    for n in range(graph.size()):
        if n not in drop:
            kept.push_back(graph.at(n))
    values, it2 = _lm(kept, values, cfg)
    return values, iters + it2, kept, bad


def _read_values(g: PoseGraph, values) -> tuple[np.ndarray, np.ndarray]:
    n = len(g.ids)
    poses = np.tile(np.eye(4), (n, 1, 1))
    scales = np.ones(n)
    if not g.sim3:
        # keys are 0..n-1 and Values iterate in key order: one C++ call for all poses
        m = np.asarray(_gtsam().utilities.extractPose3(values)).reshape(n, 4, 3)
        poses[:, :3, :3] = m[:, :3, :]
        poses[:, :3, 3] = m[:, 3, :]
        return poses, scales
    for v in range(n):
        poses[v], scales[v] = from_gtsam_value(values.atSimilarity3(v), True)
    return poses, scales

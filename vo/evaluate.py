"""Trajectory error metrics: alignment, ATE, RPE and the KITTI odometry segment metric.

Pure functions over :class:`vo.trajectory.Trajectory` (or N×4×4 arrays); poses are
camera-to-world. The two trajectories given to a metric must be in correspondence (pose i
of one matches pose i of the other): arrays or equal-length Trajectories are taken as is, two
Trajectories of different lengths are associated by timestamp first (20 ms), and
:func:`associate_trajectories` does it explicitly (by timestamp, or by index).

- Alignment (:func:`umeyama`, :func:`align`): least-squares similarity / rigid transform of the
  estimate's positions onto the reference's (Umeyama 1991), ``"sim3"``, ``"se3"`` or ``"none"``.
- ATE (:func:`ate`): Euclidean position error per pose after alignment (what ``evo_ape`` reports
  for its default translation part).
- RPE (:func:`rpe`): error of the relative motion over ``delta`` frames, translation (m) and
  rotation (deg), as ``evo_rpe`` computes it (pairs (i, i+delta) for i = 0, delta, 2·delta ...,
  or all i with ``all_pairs=True``).
- KITTI (:func:`kitti_errors`): the devkit's mean translational error (%) and rotational error
  (deg/100 m) over segments of 100, 200, ..., 800 m of GT path, starting every 10th frame.
  Sequences shorter than the shortest segment use segments scaled to their length (10 %,
  20 %, ... 80 % of the path, start at every frame) and say so in ``note``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from vo.errors import VOError
from vo.trajectory import Trajectory, associate

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP = 10
ALIGNMENTS = ("sim3", "se3", "none")


def _poses(t: Trajectory | np.ndarray) -> np.ndarray:
    p = t.poses if isinstance(t, Trajectory) else np.asarray(t, dtype=np.float64)
    return p.reshape(-1, 4, 4)


def _paired(ref: Trajectory | np.ndarray, est: Trajectory | np.ndarray,
            ) -> tuple[np.ndarray, np.ndarray]:
    """Pose arrays in correspondence. Two Trajectories of different lengths (frames the
    estimate skipped, or GT missing for some frames) are associated by timestamp (20 ms)."""
    if isinstance(ref, Trajectory) and isinstance(est, Trajectory) and len(ref) != len(est):
        ref, est = associate_trajectories(ref, est, by="time")
    return _poses(ref), _poses(est)


def _same_length(ref: np.ndarray, est: np.ndarray) -> None:
    if len(ref) != len(est):
        raise VOError(f"reference has {len(ref)} poses but estimate has {len(est)}; associate "
                      "them first (vo.evaluate.associate_trajectories)")
    if len(ref) == 0:
        raise VOError("no poses to evaluate")


# ---- alignment -----------------------------------------------------------------------------

def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True,
            ) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) minimising sum ||dst_i - (s R src_i + t)||² over N×3 point sets."""
    x = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    y = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    if len(x) != len(y):
        raise VOError(f"alignment needs equal point counts, got {len(x)} and {len(y)}")
    if len(x) < 2:
        raise VOError("alignment needs at least 2 poses")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = float(np.mean(np.sum(xc * xc, axis=1)))
    cov = yc.T @ xc / len(x)
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    if with_scale:
        if var_x < 1e-18:
            raise VOError("cannot estimate scale: the estimated positions do not move")
        s = float(np.trace(np.diag(d) @ S) / var_x)
    else:
        s = 1.0
    t = my - s * R @ mx
    return R, t, s


def similarity_matrix(R: np.ndarray, t: np.ndarray, s: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return T


def apply_similarity(poses: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """Poses mapped by x -> s R x + t (rotations stay orthonormal: R·R_i, s·R·t_i + t)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, :3] = R @ out[:, :3, :3]
    out[:, :3, 3] = (s * (R @ out[:, :3, 3].T)).T + t
    return out


@dataclass(frozen=True)
class Alignment:
    method: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    @property
    def matrix(self) -> np.ndarray:
        return similarity_matrix(self.rotation, self.translation, self.scale)


def align(ref: Trajectory | np.ndarray, est: Trajectory | np.ndarray, method: str = "sim3",
          ) -> tuple[np.ndarray, Alignment]:
    """The estimate's poses aligned onto ``ref`` (positions only) and the transform used."""
    if method not in ALIGNMENTS:
        raise VOError(f"unknown alignment {method!r} (expected one of {', '.join(ALIGNMENTS)})")
    R_, E = _paired(ref, est)
    _same_length(R_, E)
    if method == "none":
        return E.copy(), Alignment("none", np.eye(3), np.zeros(3), 1.0)
    R, t, s = umeyama(E[:, :3, 3], R_[:, :3, 3], with_scale=(method == "sim3"))
    return apply_similarity(E, R, t, s), Alignment(method, R, t, s)


# ---- statistics ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ErrorStats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, e: np.ndarray) -> ErrorStats:
        e = np.asarray(e, dtype=np.float64)
        if len(e) == 0:
            nan = float("nan")
            return cls(nan, nan, nan, nan, nan, nan, 0)
        return cls(float(np.sqrt(np.mean(e * e))), float(np.mean(e)), float(np.median(e)),
                   float(np.std(e)), float(np.min(e)), float(np.max(e)), len(e))


@dataclass(frozen=True)
class ATEResult:
    stats: ErrorStats
    errors: np.ndarray = field(repr=False)   # per-frame position error, metres
    alignment: Alignment = field(repr=False)
    aligned: np.ndarray = field(repr=False)  # the aligned estimate poses

    @property
    def rmse(self) -> float:
        return self.stats.rmse


def ate(ref: Trajectory | np.ndarray, est: Trajectory | np.ndarray, align_method: str = "sim3",
        ) -> ATEResult:
    """Absolute trajectory error (position part) after ``align_method`` alignment.

    ``errors[i]`` belongs to pose i of ``ref`` (after association, if it was needed)."""
    P, E = _paired(ref, est)
    aligned, al = align(P, E, align_method)
    err = np.linalg.norm(P[:, :3, 3] - aligned[:, :3, 3], axis=1)
    return ATEResult(ErrorStats.of(err), err, al, aligned)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of N×3×3 rotation matrices."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    c = (np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0
    axis = np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]),
                    axis=1)
    s = np.linalg.norm(axis, axis=1) / 2.0
    return np.arctan2(s, c)  # well conditioned at small angles, unlike arccos


@dataclass(frozen=True)
class RPEResult:
    delta: int
    trans: ErrorStats        # metres per delta frames
    rot_deg: ErrorStats      # degrees per delta frames
    trans_errors: np.ndarray = field(repr=False)
    rot_errors_deg: np.ndarray = field(repr=False)
    pairs: np.ndarray = field(repr=False)


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(T), 1, 1))
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    return out


def rpe(ref: Trajectory | np.ndarray, est: Trajectory | np.ndarray, delta: int = 1,
        all_pairs: bool = False) -> RPEResult:
    """Relative pose error over ``delta`` frames (apply the scale alignment beforehand)."""
    P, Q = _paired(ref, est)
    _same_length(P, Q)
    if delta < 1:
        raise VOError(f"RPE delta must be >= 1, got {delta}")
    if all_pairs:
        i = np.arange(0, len(P) - delta)
        pairs = np.column_stack((i, i + delta))
    else:
        ids = np.arange(0, len(P), delta)
        pairs = np.column_stack((ids[:-1], ids[1:]))
    if len(pairs) == 0:
        raise VOError(f"trajectory of {len(P)} poses is too short for RPE with delta {delta}")
    a, b = pairs[:, 0], pairs[:, 1]
    dP = _inv(P[a]) @ P[b]
    dQ = _inv(Q[a]) @ Q[b]
    E = _inv(dP) @ dQ
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    re = np.degrees(rotation_angle(E[:, :3, :3]))
    return RPEResult(delta, ErrorStats.of(te), ErrorStats.of(re), te, re, pairs)


# ---- KITTI devkit segments ------------------------------------------------------------------

@dataclass(frozen=True)
class KittiResult:
    t_rel: float             # mean translational error, percent
    r_rel: float             # mean rotational error, degrees per 100 m
    lengths: tuple[float, ...]
    n_segments: int
    per_length: dict = field(repr=False)   # length -> (t_rel %, r_rel deg/100m, count)
    note: str = ""


def kitti_errors(ref: Trajectory | np.ndarray, est: Trajectory | np.ndarray,
                 lengths: tuple[float, ...] = KITTI_LENGTHS, step: int = KITTI_STEP,
                 ) -> KittiResult:
    """KITTI devkit t_rel (%) / r_rel (deg/100 m). Both trajectories in the same scale."""
    P, Q = _paired(ref, est)
    _same_length(P, Q)
    d = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))))
    total = float(d[-1])
    note = ""
    if total <= min(lengths):
        if total <= 0:
            raise VOError("ground truth does not move; KITTI segment errors are undefined")
        scale = total / 1000.0
        lengths = tuple(round(L * scale, 6) for L in lengths)
        step = 1
        note = (f"sequence is only {total:.1f} m long (KITTI uses 100-800 m segments): used "
                f"segments of {lengths[0]:.2f}-{lengths[-1]:.2f} m (10-80 % of the path); not "
                "comparable to KITTI leaderboard figures")
    firsts = np.arange(0, len(P), step)
    t_parts: list[np.ndarray] = []
    r_parts: list[np.ndarray] = []
    per_length: dict[float, tuple[float, float, int]] = {}
    invP, invQ = _inv(P), _inv(Q)
    for L in lengths:
        last = np.searchsorted(d, d[firsts] + L, side="right")
        ok = last < len(P)
        if not ok.any():
            continue
        f, la = firsts[ok], last[ok]
        dP = invP[f] @ P[la]
        dQ = invQ[f] @ Q[la]
        E = _inv(dQ) @ dP
        te = np.linalg.norm(E[:, :3, 3], axis=1) / L
        re = rotation_angle(E[:, :3, :3]) / L
        t_parts.append(te)
        r_parts.append(re)
        per_length[L] = (100.0 * float(te.mean()), float(np.degrees(re.mean())) * 100, len(te))
    t_errs = np.concatenate(t_parts) if t_parts else np.zeros(0)
    r_errs = np.concatenate(r_parts) if r_parts else np.zeros(0)
    if len(t_errs) == 0:
        return KittiResult(float("nan"), float("nan"), tuple(lengths), 0, {},
                           (note + "; " if note else "") + "no complete segment")
    return KittiResult(100.0 * float(np.mean(t_errs)), float(np.degrees(np.mean(r_errs))) * 100,
                       tuple(lengths), len(t_errs), per_length, note)


# ---- whole evaluation ------------------------------------------------------------------------

def associate_trajectories(ref: Trajectory, est: Trajectory, max_dt: float = 0.02,
                           by: str = "auto") -> tuple[Trajectory, Trajectory]:
    """The matching poses of both trajectories, in ``ref`` order.

    ``by="time"`` pairs by timestamp (within ``max_dt`` s), ``"index"`` pairs pose i with pose
    i (lengths must agree), ``"auto"`` uses index when the lengths agree and the timestamps
    agree within ``max_dt``, else time.
    """
    if by not in ("auto", "time", "index"):
        raise VOError(f"unknown association {by!r} (expected auto, time or index)")
    if by == "auto":
        same = len(ref) == len(est) and np.allclose(ref.timestamps, est.timestamps,
                                                    atol=max_dt, rtol=0)
        by = "index" if same else "time"
    if by == "index":
        if len(ref) != len(est):
            raise VOError(f"reference has {len(ref)} poses but estimate has {len(est)} "
                          "(no timestamps to associate them by)")
        return ref, est
    ia, ib = associate(ref, est, max_dt)
    if len(ia) < 2:
        raise VOError(f"only {len(ia)} pose(s) match in time within {max_dt * 1000:g} ms "
                      f"(reference {ref.timestamps[0]:.3f}..{ref.timestamps[-1]:.3f} s, "
                      f"estimate {est.timestamps[0]:.3f}..{est.timestamps[-1]:.3f} s)")
    return ref.subset(ia), est.subset(ib)


@dataclass(frozen=True)
class Evaluation:
    n_poses: int
    align: str
    scale: float
    ate: ErrorStats
    rpe_delta: int
    rpe_trans: ErrorStats
    rpe_rot_deg: ErrorStats
    kitti_t_rel: float
    kitti_r_rel: float
    kitti_segments: int
    kitti_note: str
    gt_length_m: float

    def to_dict(self) -> dict:
        """Plain JSON-ready values (NaN, e.g. no complete KITTI segment, becomes None)."""
        def clean(v: object) -> object:
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, float) and not np.isfinite(v):
                return None
            return v

        return clean(asdict(self))  # type: ignore[return-value]


def evaluate(ref: Trajectory, est: Trajectory, align_method: str = "sim3", delta: int = 1,
             max_dt: float = 0.02, by: str = "auto") -> Evaluation:
    """Associate, align once, then ATE, RPE and KITTI errors of the aligned estimate."""
    r, e = associate_trajectories(ref, est, max_dt, by)
    res = ate(r, e, align_method)
    aligned = res.aligned
    rp = rpe(r.poses, aligned, delta) if len(r) > delta else None
    nan = ErrorStats.of(np.zeros(0))
    try:
        k = kitti_errors(r.poses, aligned)
    except VOError as err:  # e.g. a ground truth that does not move: ATE/RPE still stand
        k = KittiResult(float("nan"), float("nan"), (), 0, {}, err.message)
    return Evaluation(
        n_poses=len(r), align=align_method, scale=res.alignment.scale, ate=res.stats,
        rpe_delta=delta, rpe_trans=rp.trans if rp else nan, rpe_rot_deg=rp.rot_deg if rp else nan,
        kitti_t_rel=k.t_rel, kitti_r_rel=k.r_rel, kitti_segments=k.n_segments,
        kitti_note=k.note, gt_length_m=r.path_length())

"""Trajectories: timestamps plus camera-to-world poses, and the TUM / KITTI text formats.

TUM: one line per pose, ``t tx ty tz qx qy qz qw`` (Hamilton quaternion, scalar last).
KITTI: one line per pose, the 12 numbers of the 3×4 ``[R|t]`` row-major, no timestamps.
Both are read and written exactly as evo and the KITTI devkit expect.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vo.errors import VOError
from vo.fileio import atomic_write_text, read_user_text

# KITTI files print rotations to ~7 digits; anything further from orthonormal is not a pose.
ROTATION_TOLERANCE = 1e-3

log = logging.getLogger("vo.trajectory")


def _checked_rotations(R: np.ndarray, path: str | Path | None) -> np.ndarray:
    """KITTI 3×3 blocks as rotations. A block that is a uniform scale times a rotation (what
    multiplying poses by a Sim(3) matrix gives) has its scale removed, with a warning;
    anything else that is not orthonormal is a :class:`VOError`."""
    RtR = np.einsum("nji,njk->nik", R, R)
    s2 = np.trace(RtR, axis1=1, axis2=2) / 3.0
    det = np.linalg.det(R)
    ok_scaled = (s2 > 1e-12) & (det > 0)
    s = np.sqrt(np.where(ok_scaled, s2, 1.0))
    Rn = R / s[:, None, None]
    dev = np.abs(np.einsum("nji,njk->nik", Rn, Rn) - np.eye(3)).max(axis=(1, 2))
    bad = (~ok_scaled) | (dev > ROTATION_TOLERANCE)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise VOError(f"pose {i + 1}: the 3x3 part is not a rotation (|R^T R - I| = "
                      f"{np.abs(RtR[i] - np.eye(3)).max():.3g})", path)
    scaled = np.abs(s - 1.0) > ROTATION_TOLERANCE
    if np.any(scaled):
        log.warning("%s: %d pose(s) have a scaled rotation (scale %.4g at pose %d); the scale "
                    "was removed", path, int(scaled.sum()), s[np.argmax(scaled)],
                    int(np.argmax(scaled)) + 1)
        return Rn
    return R


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N×3×3) from quaternions (N×4) in ``qx qy qz qw`` order (normalised
    first; ``scipy.spatial.transform.Rotation``)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(q)) or np.any(np.linalg.norm(q, axis=1) < 1e-12):
        raise VOError("quaternion of zero length or not finite")
    if len(q) == 0:
        return np.zeros((0, 3, 3))
    return Rotation.from_quat(q).as_matrix().reshape(-1, 3, 3)


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternions (N×4, ``qx qy qz qw``, qw ≥ 0) from rotation matrices (N×3×3)."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    if len(R) == 0:
        return np.zeros((0, 4))
    q = Rotation.from_matrix(R).as_quat().reshape(-1, 4)
    return np.where(q[:, 3:4] < 0, -q, q)


def slerp_rotations(R0: np.ndarray, R1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-wise spherical interpolation between rotations ``R0[i]`` and ``R1[i]`` (N×3×3) at
    fractions ``u[i]``, along the shortest arc: ``R0 exp(u log(R0^T R1))``, the formula of
    ``scipy.spatial.transform.Slerp``, here for N independent pairs at once."""
    r0 = Rotation.from_matrix(np.asarray(R0, dtype=np.float64).reshape(-1, 3, 3))
    r1 = Rotation.from_matrix(np.asarray(R1, dtype=np.float64).reshape(-1, 3, 3))
    step = (r0.inv() * r1).as_rotvec().reshape(-1, 3)       # angle in [0, pi]: shortest arc
    u = np.asarray(u, dtype=np.float64).reshape(-1, 1)
    return (r0 * Rotation.from_rotvec(step * u)).as_matrix().reshape(-1, 3, 3)


@dataclass(frozen=True)
class Trajectory:
    """``timestamps`` (N,) in seconds and ``poses`` (N×4×4), camera-to-world."""

    timestamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        p = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(t) != len(p):
            raise VOError(f"trajectory has {len(t)} timestamps but {len(p)} poses")
        object.__setattr__(self, "timestamps", t)
        object.__setattr__(self, "poses", p)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        return self.poses[:, :3, :3]

    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def subset(self, idx: np.ndarray) -> Trajectory:
        idx = np.asarray(idx)
        return Trajectory(self.timestamps[idx], self.poses[idx])

    def interpolate(self, times: np.ndarray, max_gap: float = 0.1, max_dt: float = 0.02,
                    ) -> tuple[Trajectory, np.ndarray]:
        """Poses at ``times``: interpolated (linear position, slerp rotation) between the two
        samples around each time when they are at most ``max_gap`` s apart, else the nearest
        sample if it is within ``max_dt`` s. Returns the poses that could be found and a mask
        over ``times`` saying which. Slerp takes the shortest arc (:func:`slerp_rotations`).
        """
        return interpolate_poses(self, times, max_gap=max_gap, max_dt=max_dt)

    # ---- TUM -------------------------------------------------------------------------------
    def to_tum(self, path: str | Path) -> None:
        q = rot_to_quat(self.rotations) if len(self) else np.zeros((0, 4))
        rows = np.column_stack((self.timestamps, self.positions, q)) if len(self) else []
        lines = [
            f"{r[0]:.6f} " + " ".join(f"{v:.9g}" for v in r[1:]) for r in rows
        ]
        atomic_write_text(path, "".join(line + "\n" for line in lines))

    @classmethod
    def from_tum(cls, path: str | Path, strict: bool = False) -> Trajectory:
        """Read a TUM file; ``strict``: its timestamps must increase (ground truth, files to
        associate by time), else :class:`VOError` names the line."""
        rows = _read_numeric_rows(path, 8, "TUM (t tx ty tz qx qy qz qw)")
        if not rows:
            raise VOError("no poses in TUM trajectory file", path)
        a = np.array(rows)
        if strict:
            _check_times(a[:, 0], _data_line_numbers(path), path)
        try:
            R = quat_to_rot(a[:, 4:8])
        except VOError as e:
            raise VOError(e.message, path) from None
        poses = np.tile(np.eye(4), (len(a), 1, 1))
        poses[:, :3, :3] = R
        poses[:, :3, 3] = a[:, 1:4]
        return cls(a[:, 0], poses)

    # ---- KITTI -----------------------------------------------------------------------------
    def to_kitti(self, path: str | Path) -> None:
        lines = [" ".join(f"{v:.9e}" for v in p[:3, :].reshape(-1)) for p in self.poses]
        atomic_write_text(path, "".join(line + "\n" for line in lines))

    @classmethod
    def from_kitti(cls, path: str | Path, timestamps: np.ndarray | None = None) -> Trajectory:
        rows = _read_numeric_rows(path, 12, "KITTI (12 numbers of a 3x4 [R|t])")
        if not rows:
            raise VOError("no poses in KITTI trajectory file", path)
        a = np.array(rows).reshape(-1, 3, 4)
        a[:, :, :3] = _checked_rotations(a[:, :, :3], path)
        poses = np.tile(np.eye(4), (len(a), 1, 1))
        poses[:, :3, :] = a
        if timestamps is None:
            timestamps = np.arange(len(a), dtype=np.float64)
        elif len(timestamps) != len(a):
            raise VOError(f"{len(a)} poses but {len(timestamps)} timestamps", path)
        return cls(np.asarray(timestamps, dtype=np.float64), poses)

    @classmethod
    def load(cls, path: str | Path, fmt: str | None = None) -> Trajectory:
        """Read TUM or KITTI, deciding by the column count of the first data line if not told."""
        fmt = fmt or detect_format(path)
        return cls.from_tum(path) if fmt == "tum" else cls.from_kitti(path)

    def save(self, path: str | Path, fmt: str = "tum") -> None:
        if fmt == "tum":
            self.to_tum(path)
        elif fmt == "kitti":
            self.to_kitti(path)
        else:
            raise VOError(f"unknown trajectory format {fmt!r} (expected tum or kitti)", path)


def detect_format(path: str | Path) -> str:
    for line in _read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        n = len(s.replace(",", " ").split())
        if n == 8:
            return "tum"
        if n == 12:
            return "kitti"
        raise VOError(f"cannot tell the trajectory format: first data line has {n} columns "
                      "(TUM has 8, KITTI 12)", path)
    raise VOError("trajectory file has no data lines", path)


def _read_lines(path: str | Path) -> list[str]:
    return read_user_text(path, "trajectory file", expected="; expected TUM or KITTI text"
                          ).splitlines()


def _check_times(t: np.ndarray, lines: list[int], path: str | Path) -> None:
    """TUM timestamps must increase strictly (association and interpolation need it)."""
    d = np.diff(t)
    if len(d) and not (d > 0).all():
        k = int(np.argmax(d <= 0)) + 1
        what = "duplicate timestamp" if d[k - 1] == 0 else "timestamps not sorted"
        raise VOError(f"line {lines[k]}: {what} ({t[k]:.6f} after {t[k - 1]:.6f})", path)


def _data_line_numbers(path: str | Path) -> list[int]:
    return [k for k, line in enumerate(_read_lines(path), start=1)
            if line.strip() and not line.strip().startswith("#")]


def _read_numeric_rows(path: str | Path, ncols: int, what: str) -> list[list[float]]:
    rows: list[list[float]] = []
    for lineno, line in enumerate(_read_lines(path), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != ncols:
            raise VOError(f"line {lineno}: expected {ncols} numbers for {what}, got {len(parts)}",
                          path)
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise VOError(f"line {lineno}: not a number in {what} line", path) from None
        if not all(np.isfinite(vals)):
            raise VOError(f"line {lineno}: non-finite value", path)
        rows.append(vals)
    return rows


# ---- association and interpolation -------------------------------------------------------------

def associate(a: Trajectory | np.ndarray, b: Trajectory | np.ndarray, max_dt: float = 0.02,
              offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pair timestamps of ``a`` with those of ``b`` (shifted by ``offset``) one-to-one.

    Each pair is the nearest couple within ``max_dt`` seconds; pairs are chosen greedily by
    increasing time difference, so no stamp is used twice. Returns index arrays ``(ia, ib)``
    sorted by ``ia``.
    """
    ta = np.asarray(a.timestamps if isinstance(a, Trajectory) else a, dtype=np.float64)
    tb = np.asarray(b.timestamps if isinstance(b, Trajectory) else b, dtype=np.float64) + offset
    if len(ta) == 0 or len(tb) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.argsort(tb, kind="stable")
    sb = tb[order]
    cand_a: list[np.ndarray] = []
    cand_b: list[np.ndarray] = []
    pos = np.searchsorted(sb, ta)
    for shift in (-1, 0):  # the neighbours on each side in sorted b
        j = pos + shift
        ok = (j >= 0) & (j < len(sb))
        cand_a.append(np.nonzero(ok)[0])
        cand_b.append(order[j[ok]])
    ia = np.concatenate(cand_a)
    ib = np.concatenate(cand_b)
    d = np.abs(ta[ia] - tb[ib])
    keep = d <= max_dt
    ia, ib, d = ia[keep], ib[keep], d[keep]
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs: list[tuple[int, int]] = []
    for k in np.lexsort((ib, ia, d)):
        i, j = int(ia[k]), int(ib[k])
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j))
    pairs.sort()
    if not pairs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    out = np.array(pairs, dtype=np.int64)
    return out[:, 0], out[:, 1]


def interpolate_poses(traj: Trajectory, times: np.ndarray, max_gap: float = 0.1,
                      max_dt: float = 0.02) -> tuple[Trajectory, np.ndarray]:
    """See :meth:`Trajectory.interpolate`."""
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    mask = np.zeros(len(t), bool)
    if len(traj) == 0 or len(t) == 0:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4))), mask
    order = np.argsort(traj.timestamps, kind="stable")
    ts = traj.timestamps[order]
    P = traj.poses[order]
    hi = np.searchsorted(ts, t, side="left")
    lo = hi - 1
    out = np.tile(np.eye(4), (len(t), 1, 1))
    # exact hits and bracketed times
    exact = (hi < len(ts)) & (ts[np.minimum(hi, len(ts) - 1)] == t)
    out[exact] = P[hi[exact]]
    mask |= exact
    br = (~exact) & (lo >= 0) & (hi < len(ts))
    if br.any():
        l, h = lo[br], hi[br]
        gap = ts[h] - ts[l]
        ok = gap <= max_gap
        idx = np.nonzero(br)[0][ok]
        l, h, gap = l[ok], h[ok], gap[ok]
        u = (t[idx] - ts[l]) / np.where(gap > 0, gap, 1.0)
        out[idx, :3, :3] = slerp_rotations(P[l, :3, :3], P[h, :3, :3], u)
        out[idx, :3, 3] = (1 - u)[:, None] * P[l, :3, 3] + u[:, None] * P[h, :3, 3]
        mask[idx] = True
    rest = np.nonzero(~mask)[0]
    if len(rest):
        cand = np.stack([np.clip(lo[rest], 0, len(ts) - 1), np.clip(hi[rest], 0, len(ts) - 1)])
        d = np.abs(ts[cand] - t[rest][None, :])
        best = cand[np.argmin(d, axis=0), np.arange(len(rest))]
        ok = np.abs(ts[best] - t[rest]) <= max_dt
        out[rest[ok]] = P[best[ok]]
        mask[rest[ok]] = True
    return Trajectory(t[mask], out[mask]), mask

"""The VO's small local map: keyframes (features + which map point each one observes) and 3-D
points, plus the per-frame records from which the output trajectory is composed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vo.features import Features


@dataclass
class Keyframe:
    id: int
    frame: int                   # position of the frame in the processed sequence
    T_cw: np.ndarray             # world -> camera
    xy: np.ndarray               # N×2 undistorted pixels (geometry)
    raw_xy: np.ndarray           # N×2 raw pixels (KLT tracks live in the raw image)
    desc: np.ndarray | None      # N×D descriptors (None in KLT mode)
    pids: np.ndarray             # N map-point ids, -1 where none

    @property
    def n_points(self) -> int:
        return int((self.pids >= 0).sum())


@dataclass
class MapPoints:
    """Growable array of world points; ``alive`` is False for points dropped as outliers."""

    xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    alive: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    desc: np.ndarray | None = None   # latest descriptor of each point (descriptor mode)
    n: int = 0

    def add(self, X: np.ndarray, desc: np.ndarray | None = None) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        need = self.n + len(X)
        if need > len(self.xyz):
            cap = max(need, 2 * len(self.xyz), 1024)
            xyz = np.zeros((cap, 3))
            xyz[: self.n] = self.xyz[: self.n]
            alive = np.zeros(cap, dtype=bool)
            alive[: self.n] = self.alive[: self.n]
            if desc is not None:
                d = np.zeros((cap, desc.shape[1]), dtype=desc.dtype)
                if self.desc is not None:
                    d[: self.n] = self.desc[: self.n]
                self.desc = d
            self.xyz, self.alive = xyz, alive
        ids = np.arange(self.n, need)
        self.xyz[ids] = X
        self.alive[ids] = True
        if desc is not None and self.desc is not None:
            self.desc[ids] = desc
        self.n = need
        return ids

    def valid(self, pids: np.ndarray) -> np.ndarray:
        pids = np.asarray(pids)
        ok = pids >= 0
        ok[ok] = self.alive[pids[ok]]
        return ok


@dataclass
class FrameRecord:
    """Pose of one frame relative to its reference keyframe: ``T_cw = T_rel @ kf.T_cw``."""

    kf_id: int
    T_rel: np.ndarray
    timestamp: float
    status: str                  # keyframe | tracked | rotation | init | filled
    inliers: int = 0
    matches_before: int = 0
    matches_after: int = 0


@dataclass
class Observation:
    """One frame's correspondences to the current keyframe."""

    feats: Features | None       # descriptor mode: this frame's features (all of them)
    feats_u: np.ndarray | None   # ... undistorted
    cur_idx: np.ndarray          # per correspondence: index into feats (KLT: into the tracks)
    kf_i: np.ndarray             # per correspondence: keyframe feature index
    p_cur: np.ndarray            # per correspondence: undistorted pixel in this frame
    raw_cur: np.ndarray          # per correspondence: raw pixel in this frame
    n_before: int = 0
    n_after: int = 0
    pyr: np.ndarray | None = None  # this frame's grey image for LK
    max_dist: float = np.inf       # largest descriptor distance among the ratio-test matches
    extra_cur: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    extra_pid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @staticmethod
    def nothing(feats: Features | None = None, feats_u: np.ndarray | None = None,
                pyr: np.ndarray | None = None) -> Observation:
        z = np.zeros(0, dtype=np.int64)
        return Observation(feats, feats_u, z, z.copy(), np.zeros((0, 2)), np.zeros((0, 2)), 0, 0,
                           pyr)


# ---- the VO's keyframes as data (for retrieval and mapping: loop closure, offline BA) ----------
COVISIBLE_MIN_SHARED = 15        # keyframes sharing at least this many map points are covisible


@dataclass(frozen=True)
class KeyframeData:
    """One keyframe as the VO left it, detached from the tracker."""

    id: int
    frame: int                   # row of the trajectory (position in the processed sequence)
    timestamp: float
    T_wc: np.ndarray             # camera-to-world, in the trajectory's units
    xy: np.ndarray               # N×2 undistorted pixels
    desc: np.ndarray | None      # N×D descriptors (None in KLT mode)
    pids: np.ndarray             # N map-point ids into MapSnapshot.points, -1 = none
    covisible: tuple[int, ...]   # keyframes sharing >= COVISIBLE_MIN_SHARED points, most first


@dataclass(frozen=True)
class MapSnapshot:
    """The VO's keyframes, map points and the attachment of every frame to its keyframe.

    ``T_cw(row) = frame_T_rel[row] @ inv(T_wc of keyframe frame_kf[row])`` reproduces the VO's
    own trajectory (before any metric rescaling by the camera height, which ``scale`` records:
    metres per map unit, 1.0 when the run has no metric scale; ``T_wc`` and ``points`` are in
    map units times ``scale``).
    """

    camera: object               # vo.camera.PinholeCamera of the undistorted pixels ``xy``
    keyframes: tuple[KeyframeData, ...]
    points: np.ndarray           # M×3 world points
    point_alive: np.ndarray      # M bool: False for points dropped as outliers
    frame_kf: np.ndarray         # per trajectory row: id of its reference keyframe
    frame_T_rel: np.ndarray      # per trajectory row: 4×4 pose relative to that keyframe
    scale: float = 1.0

    def keyframe(self, kf_id: int) -> KeyframeData:
        for kf in self.keyframes:
            if kf.id == kf_id:
                return kf
        raise KeyError(kf_id)


def covisibility(pids_by_kf: dict[int, np.ndarray], valid: MapPoints,
                 min_shared: int = COVISIBLE_MIN_SHARED) -> dict[int, tuple[int, ...]]:
    """For each keyframe the others that observe at least ``min_shared`` of the same live map
    points, most shared first."""
    owners: dict[int, list[int]] = {}
    for kid, pids in pids_by_kf.items():
        live = np.unique(pids[valid.valid(pids)])
        for p in live.tolist():
            owners.setdefault(p, []).append(kid)
    shared: dict[int, dict[int, int]] = {k: {} for k in pids_by_kf}
    for ks in owners.values():
        for a in ks:
            for b in ks:
                if a != b:
                    shared[a][b] = shared[a].get(b, 0) + 1
    return {k: tuple(sorted((b for b, n in s.items() if n >= min_shared),
                            key=lambda b: (-s[b], b)))
            for k, s in shared.items()}


def snapshot(keyframes: dict[int, Keyframe], mapping: MapPoints, records: list[FrameRecord],
             camera, scale: float = 1.0) -> MapSnapshot:
    """Freeze the VO's state (call after the last bundle adjustment was applied)."""
    s = float(scale) if np.isfinite(scale) and scale > 0 else 1.0
    cov = covisibility({k: kf.pids for k, kf in keyframes.items()}, mapping)
    kfs = []
    for k in sorted(keyframes):
        kf = keyframes[k]
        T_wc = np.linalg.inv(kf.T_cw)
        T_wc[:3, 3] *= s
        kfs.append(KeyframeData(
            id=kf.id, frame=kf.frame, timestamp=float(records[kf.frame].timestamp)
            if kf.frame < len(records) else float("nan"),
            T_wc=T_wc, xy=kf.xy.copy(), desc=None if kf.desc is None else kf.desc.copy(),
            pids=kf.pids.copy(), covisible=cov.get(k, ())))
    T_rel = np.array([r.T_rel for r in records]).reshape(-1, 4, 4).copy()
    T_rel[:, :3, 3] *= s
    return MapSnapshot(camera=camera, keyframes=tuple(kfs), points=mapping.xyz[: mapping.n] * s,
                       point_alive=mapping.alive[: mapping.n].copy(),
                       frame_kf=np.array([r.kf_id for r in records], dtype=np.int64),
                       frame_T_rel=T_rel, scale=s)

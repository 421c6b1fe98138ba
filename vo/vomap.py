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

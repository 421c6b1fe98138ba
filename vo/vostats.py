"""Run statistics of the VO and its result type."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vo.trajectory import Trajectory


@dataclass
class VOStats:
    frames: int = 0
    keyframes: int = 0
    inliers: list[int] = field(default_factory=list)         # per frame (PnP or E inliers)
    matches_before: list[int] = field(default_factory=list)  # per frame, before ratio test
    matches_after: list[int] = field(default_factory=list)   # per frame, after ratio test
    status: list[str] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)          # frames filled by prediction
    # wall time: of the process() calls, or (run_vo) of the whole run with its read-ahead,
    # so reading/decoding frames that the read-ahead could not hide is included
    seconds: float = 0.0
    kf_reasons: list = field(default_factory=list)
    fused_points: int = 0            # broken tracks linked to their older map point (fuse_points)
    ground_keyframes: int = 0        # ground planes found (keyframes + frame pairs; camera_height)
    metric_scale: float = float("nan")  # median metres per map unit from the ground plane

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.seconds / max(self.frames, 1)

    def summary(self) -> dict[str, float | int]:
        inl = np.array(self.inliers, dtype=float)
        return {
            "frames": self.frames, "keyframes": self.keyframes, "failures": len(self.failed),
            "median_inliers": float(np.median(inl)) if len(inl) else 0.0,
            "min_inliers": int(inl.min()) if len(inl) else 0,
            "mean_matches_before_ratio": float(np.mean(self.matches_before or [0])),
            "mean_matches_after_ratio": float(np.mean(self.matches_after or [0])),
            "ms_per_frame": round(self.ms_per_frame, 2),
        }


@dataclass
class VOResult:
    trajectory: Trajectory
    stats: VOStats
    # the keyframes, map points and frame attachments as frozen data (vo.vomap.MapSnapshot)
    map: object | None = None

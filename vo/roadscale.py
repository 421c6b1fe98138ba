"""Road tracks for the camera-height scale: road corners of each frame tracked into the next.

The pairs are collected while the VO runs and triangulated at the end with the final poses
(:func:`vo.ground.metric_trajectory`), which fits the ground plane and fixes the metric scale.
"""

from __future__ import annotations

import numpy as np

from vo.camera import PinholeCamera
from vo.ground import road_mask, track_ground

__all__ = ["RoadTracks"]


class RoadTracks:
    """Road-corner pairs (trajectory row, undistorted px in the previous frame, in this one)."""

    def __init__(self, camera: PinholeCamera, refine_window: int = 0) -> None:
        self.camera = camera
        self.refine_window = refine_window   # VOConfig.ground_refine_window
        self.pairs: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._prev: tuple[np.ndarray, str] | None = None
        self._mask: np.ndarray | None = None

    def add(self, grey: np.ndarray, status: str, row: int) -> None:
        """Track the previous frame's road corners into ``grey`` (this frame, of ``status``);
        ``row`` is the trajectory row the pair is filed under. Frames filled by prediction
        are skipped (their pose is not measured)."""
        prev, self._prev = self._prev, (grey, status)
        if prev is None or prev[1] == "filled" or status == "filled":
            return
        if self._mask is None or self._mask.shape != grey.shape[:2]:
            self._mask = road_mask(grey.shape, self.camera.cx, self.camera.cy)
        p0, p1 = track_ground(prev[0], grey, self._mask,
                              refine_window=self.refine_window)
        if len(p0):
            self.pairs.append((row, self.camera.undistort_points(p0),
                               self.camera.undistort_points(p1)))

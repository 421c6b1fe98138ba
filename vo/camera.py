"""Pinhole camera model with OpenCV distortion, and its calibration-file loaders.

Loaders (see :func:`load_camera`): ``intrinsics.json`` (fx, fy, cx, cy, width, height,
distortion in OpenCV order k1, k2, p1, p2[, k3...]), KITTI ``calib.txt`` (the P0 line, with or
without its ``P0:`` label), OpenCV YAML (``cv2.FileStorage``: camera_matrix +
distortion_coefficients) and ROS ``camera_info`` YAML.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from vo.errors import VOError


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of one camera. ``dist`` holds OpenCV distortion coefficients (may be empty)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise VOError(f"focal length must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if not (np.isfinite(self.cx) and np.isfinite(self.cy)):
            raise VOError(f"principal point must be finite, got cx={self.cx}, cy={self.cy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise VOError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        """3×3 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def is_distorted(self) -> bool:
        return any(abs(d) > 0.0 for d in self.dist)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), the order OpenCV expects."""
        return (self.width, self.height)

    def undistorted(self) -> PinholeCamera:
        """The same intrinsics without distortion (for undistorted images or points)."""
        return replace(self, dist=())

    def scaled(self, factor: float) -> PinholeCamera:
        """Intrinsics for the image resized by ``factor`` (pixel centres kept consistent)."""
        return PinholeCamera(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=round(self.width * factor),
            height=round(self.height * factor),
            dist=self.dist,
        )

    def undistort_points(self, pts: np.ndarray) -> np.ndarray:
        """Pixel points (N×2) with distortion removed, still in pixels of :meth:`undistorted`."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if not self.is_distorted or len(pts) == 0:
            return pts.copy()
        import cv2

        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.dist_array, P=self.K)
        return out.reshape(-1, 2)

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points (z forward) to N×2 pixels, ignoring distortion."""
        p = np.asarray(pts_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        return np.column_stack((self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy))

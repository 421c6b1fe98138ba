"""Off-track avoidance with the two downward side cameras (seed study Part 1 IV-B4, Part 2 V-4).

Each side camera has a region of search (ROS) in which a boundary appears only when the kart is
near it. Only the ROS is processed. A marking found there gives a steer away from it that grows
with its closeness: 0 where the line enters the ROS on its outer side, 1 at its inner side (the
side nearest the kart). The left camera gives S_Right (>= 0), the right camera S_Left (<= 0);
both are 0 when no line is seen.

Where a camera looks sideways the boundary runs across the image and closeness is measured
vertically (inner side ``bottom``); the ROS is then transposed so the same line machinery (which
expects lines closer to vertical than horizontal) applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from lanefollow.boundaries import check_image
from lanefollow.config import LaneConfig, Rect
from lanefollow.lines import Segment, hough_candidates, segment_x_at
from lanefollow.preprocess import Preprocessor
from lanefollow.ridge import fit_marking

MAX_FITS = 2


@dataclass(frozen=True)
class SideReading:
    value: float                  # S_Right (left camera, >= 0) or S_Left (right camera, <= 0)
    closeness: float              # 0..1, 0 when no line
    line: Segment | None          # in the side camera's image
    reason: str


def _transpose_rect(r: Rect) -> Rect:
    return (r[1], r[0], r[3], r[2])


class OffTrackDetector:
    """One side camera: ``camera`` is "left" (gives S_Right) or "right" (gives S_Left)."""

    def __init__(self, cfg: LaneConfig, camera: str) -> None:
        if camera not in ("left", "right"):
            raise ValueError("camera must be 'left' or 'right'")
        self.camera = camera
        ros = cfg.ros_left if camera == "left" else cfg.ros_right
        inner = cfg.ros_inner_left if camera == "left" else cfg.ros_inner_right
        self.transposed = inner in ("top", "bottom")
        self.ros = _transpose_rect(ros) if self.transposed else ros
        self.inner = {"top": "left", "bottom": "right"}.get(inner, inner)
        self.cfg = replace(cfg, channel=cfg.side_channel, exclude=(), tophat=cfg.side_tophat,
                           angle_narrow=(0.0, 70.0), angle_max=(0.0, 70.0),
                           vertical_band_deg=0.0, vp_band=(-9.0, 9.0),
                           ridge_min_support=0.15, min_length=0.25, ridge_per_row=0.0,
                           ridge_halfwidth=cfg.side_ridge_halfwidth,
                           hough_votes=cfg.side_hough_votes)
        self.pre = Preprocessor(self.cfg, channel=cfg.side_channel, region=self.ros)
        self.gain = cfg.offtrack_gain
        self.sign = 1.0 if camera == "left" else -1.0

    def read(self, image: np.ndarray | None) -> SideReading:
        bad = check_image(image)
        if bad:
            return SideReading(0.0, 0.0, None, bad)
        assert image is not None
        img = cv2.transpose(image) if self.transposed else image
        prep = self.pre.run(img)
        cands = hough_candidates(prep, self.cfg)
        if len(cands) == 0:
            return SideReading(0.0, 0.0, None, "no line in the region of search")
        h, w = img.shape[:2]
        x0, x1 = self.ros[0] * w, self.ros[2] * w
        y_mid = 0.5 * (self.ros[1] + self.ros[3]) * h
        best: tuple[float, Segment] | None = None
        for i in np.argsort(-cands.weight, kind="stable")[:MAX_FITS]:
            fit = fit_marking(prep, float(cands.angle[i]), float(cands.x_ref[i]), cands.y_ref,
                              self.cfg)
            if fit is None:
                continue
            x = segment_x_at(fit.segment, y_mid)
            if not math.isfinite(x):
                continue
            c = (x - x0) / max(x1 - x0, 1.0)
            c = c if self.inner == "right" else 1.0 - c
            c = min(1.0, max(0.0, c))
            if best is None or c > best[0]:
                best = (c, fit.segment)
        if best is None:
            return SideReading(0.0, 0.0, None, "no marking in the region of search")
        c, seg = best
        if self.transposed:
            seg = (seg[1], seg[0], seg[3], seg[2])
        value = self.sign * min(1.0, self.gain * c)
        return SideReading(value, c, seg, f"boundary in the {self.camera} camera, closeness "
                                          f"{c:.2f}")

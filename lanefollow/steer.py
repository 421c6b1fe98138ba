"""Steer from the lane boundaries of the centre camera. Convention: positive = turn right.

Two methods, both from the seed study:

* ``vanishing_point_steer`` (Part 1, the SDC go-kart): the angle between the image's vertical
  through the bottom centre and the line to the boundaries' intersection. It sees only the
  heading error: a kart parallel to the lane but off its centre gets no correction.
* ``intercept_angle_steer`` (Part 2): each boundary, extended to its own image side (x = 0 for
  the left one, x = W - 1 for the right), meets it at a height y above the bottom row; with half
  the image width as the other leg, theta = atan(y / (W/2)). A kart right of the lane centre sees
  the left line higher (theta1 up) and the right line lower (theta2 down), and a kart yawed right
  sees the same, so steer = (theta2 - theta1) / S_max corrects both the lateral and the heading
  error (seed Eq. 1, Table I: theta1 > theta2 -> left).

Missing boundary: ``extreme`` is the seed's handling (the image's extreme column stands in for a
missing boundary in the vanishing-point steer; the intercept steer uses its one-boundary form
(theta1 - theta2) / S_max with the missing angle 0). ``sum`` is the improvement the seed proposed:
for a fixed camera height and lane width theta1 + theta2 stays (nearly) constant, so the missing
angle is that constant minus the seen one. The constant comes from the camera geometry
(``geometry.lane_lines``) or is learnt as a running mean over frames that see both boundaries.
The sum is only constant to first order (for the kart camera it drops from 35.2 to 30.7 degrees
at 20 cm off-centre), so ``width`` uses the exact form of the same idea: the seen line's lateral
distance d follows from its intercept, the camera height and pitch; the other boundary is a lane
width away (``geometry.missing_angle_from_width``); heading errors make it approximate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lanefollow.boundaries import LaneBoundaries
from lanefollow.config import LaneConfig
from lanefollow.geometry import lane_lines, missing_angle_from_width
from lanefollow.lines import Segment, line_intersection, segment_y_at

VP_ROWS = 50        # vanishing_one_boundary "horizon": the median vanishing row of this many
#                     last two-boundary frames ...
VP_MIN = 5          # ... once this many were seen (before: the image's extreme column)


@dataclass(frozen=True)
class SteerCommand:
    """One decision: steer in [-1, 1] (positive = right), throttle in [0, 1], where it came from
    (``centre``, ``offtrack-left``, ``offtrack-right``, ``hold``, ``stop``) and why."""

    steer: float
    throttle: float
    source: str
    reason: str


def _clip(v: float) -> float:
    return max(-1.0, min(1.0, v))


def intercept_angle(seg: Segment, width: int, height: int, side: str) -> float:
    """theta (degrees) of one boundary: where it meets its own image side, as an angle seen from
    the bottom centre over half the image width (positive above the bottom row)."""
    x_side = 0.0 if side == "left" else width - 1.0
    y = segment_y_at(seg, x_side)
    up = (height - 1.0) - y
    if not math.isfinite(up):  # a vertical line never meets the side
        x = seg[0]
        inside = x > x_side if side == "left" else x < x_side
        up = math.inf if inside else -math.inf
    return math.degrees(math.atan2(up, (width - 1) / 2.0))


def intercept_angles(b: LaneBoundaries, width: int, height: int,
                     ) -> tuple[float | None, float | None]:
    t1 = None if b.left is None else intercept_angle(b.left, width, height, "left")
    t2 = None if b.right is None else intercept_angle(b.right, width, height, "right")
    return t1, t2


def geometric_angle_sum(cfg: LaneConfig, camera: object | None = None) -> float:
    """theta1 + theta2 of a kart on the lane centre, heading along it (degrees)."""
    left, right = lane_lines(cfg, 0.0, 0.0, camera)
    w = int(getattr(camera, "width", cfg.width)) if camera is not None else cfg.width
    h = int(getattr(camera, "height", cfg.height)) if camera is not None else cfg.height
    return intercept_angle(left, w, h, "left") + intercept_angle(right, w, h, "right")


def intercept_angle_steer(b: LaneBoundaries, width: int, height: int, s_max_deg: float,
                          missing: str = "sum", angle_sum: float | None = None,
                          geometry: tuple[LaneConfig, object | None] | None = None,
                          ) -> tuple[float | None, str]:
    """(steer or None, reason) from the intercept angles (seed Part 2, Eq. 1)."""
    t1, t2 = intercept_angles(b, width, height)
    if t1 is not None and t2 is not None:
        return _clip((t2 - t1) / s_max_deg), f"both boundaries: theta1 {t1:.1f}, theta2 {t2:.1f}"
    if t1 is None and t2 is None:
        return None, "no boundary"
    if missing == "width" and geometry is not None:
        cfg, camera = geometry
        seen = "left" if t1 is not None else "right"
        other = missing_angle_from_width(t1 if t1 is not None else t2, seen, cfg, camera)
        if other is not None:
            if t1 is None:
                t1 = other
            else:
                t2 = other
            assert t1 is not None and t2 is not None
            return _clip((t2 - t1) / s_max_deg), (
                f"{seen} only: other boundary one lane width away (theta {other:.1f})")
        missing = "sum"
    if missing == "sum" and angle_sum is not None:
        if t1 is None:
            assert t2 is not None
            t1 = angle_sum - t2
            why = f"right only: theta1 = {angle_sum:.1f} - theta2 {t2:.1f}"
        else:
            t2 = angle_sum - t1
            why = f"left only: theta2 = {angle_sum:.1f} - theta1 {t1:.1f}"
        return _clip((t2 - t1) / s_max_deg), why
    a1 = 0.0 if t1 is None else t1
    a2 = 0.0 if t2 is None else t2
    return _clip((a1 - a2) / s_max_deg), "one boundary (seed rule, missing angle 0)"


def vanishing_point_steer(b: LaneBoundaries, width: int, height: int, s_max_deg: float,
                          horizon_row: float | None = None) -> tuple[float | None, str]:
    """(steer or None, reason): heading towards the boundaries' intersection (seed Part 1, Eq. 1
    and 2); a missing boundary is replaced by the image's extreme column on its side, or, given
    ``horizon_row`` (the run's vanishing row), the heading is towards where the one boundary
    meets that row."""
    if b.left is None and b.right is None:
        return None, "no boundary"
    if b.count == 1 and horizon_row is not None:
        seg = b.left if b.left is not None else b.right
        assert seg is not None
        x1, y1, x2, y2 = seg
        if abs(y1 - y2) > 1e-9 and horizon_row < height - 1.0:
            xv = x1 + (horizon_row - y1) * (x2 - x1) / (y2 - y1)
            theta = math.degrees(math.atan2(xv - (width - 1) / 2.0, height - 1.0 - horizon_row))
            return _clip(theta / s_max_deg), (f"one boundary to the run's horizon (row "
                                              f"{horizon_row:.0f}): heading {theta:.1f} deg")
    left = b.left if b.left is not None else (0.0, height - 1.0, 0.0, 0.0)
    right = b.right if b.right is not None else (width - 1.0, height - 1.0, width - 1.0, 0.0)
    vp = line_intersection(left, right)
    why = "both boundaries" if b.count == 2 else "extreme column for the missing boundary"
    if vp is None:
        return 0.0, why + " (parallel)"
    xb, yb = (width - 1) / 2.0, height - 1.0
    xv, yv = vp
    if yv > yb:  # intersection below the bottom row: lines diverge upwards, no usable heading
        return None, why + " (intersection below the image)"
    theta = math.degrees(math.atan2(xv - xb, yb - yv))
    return _clip(theta / s_max_deg), why + f": heading {theta:.1f} deg"


class SteerEstimator:
    """The centre-camera steer with the settings of a :class:`LaneConfig`; learns the angle sum
    online when ``angle_sum_source = "learn"``."""

    def __init__(self, cfg: LaneConfig, camera: object | None = None) -> None:
        self.cfg = cfg
        self.camera = camera
        self.angle_sum = cfg.angle_sum_deg if cfg.angle_sum_deg else None
        if self.angle_sum is None:
            try:
                self.angle_sum = geometric_angle_sum(cfg, camera)
            except ValueError:
                self.angle_sum = None
        self._n = 10 if self.angle_sum is not None else 0  # the prior counts as 10 frames
        self._vp_rows: list[float] = []   # vanishing rows of the last two-boundary frames

    def _vp_row(self, b: LaneBoundaries) -> float | None:
        """The run's horizon for a frame with one boundary: the median vanishing row of the
        last VP_ROWS frames with both (None before VP_MIN of them)."""
        if self.cfg.vanishing_one_boundary != "horizon":
            return None
        if b.left is not None and b.right is not None:
            vp = line_intersection(b.left, b.right)
            if vp is not None and vp[1] < min(b.left[1], b.right[1]):
                self._vp_rows.append(float(vp[1]))
                del self._vp_rows[:-VP_ROWS]
            return None
        if len(self._vp_rows) < VP_MIN:
            return None
        return float(np.median(self._vp_rows))

    def __call__(self, b: LaneBoundaries, width: int, height: int) -> tuple[float | None, str]:
        cfg = self.cfg
        if cfg.steer_method == "vanishing":
            v, why = vanishing_point_steer(b, width, height, cfg.s_max_deg, self._vp_row(b))
        else:
            if cfg.angle_sum_source == "learn" and b.count == 2:
                t1, t2 = intercept_angles(b, width, height)
                assert t1 is not None and t2 is not None
                self._n += 1
                rate = max(0.02, 1.0 / self._n)
                s = t1 + t2
                self.angle_sum = s if self.angle_sum is None else (
                    self.angle_sum + rate * (s - self.angle_sum))
            v, why = intercept_angle_steer(b, width, height, cfg.s_max_deg,
                                           cfg.missing_boundary, self.angle_sum,
                                           (cfg, self.camera))
        if v is None:
            return None, why
        return _clip(cfg.steer_gain * v), why

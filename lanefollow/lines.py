"""Candidate lines from the edge map (standard or probabilistic Hough) and line geometry.

A candidate is stored as its angle from the image vertical (radians; positive when the line leans
to the right going up, as a left lane boundary does) and the column where it crosses a reference
row ``y_ref`` (the bottom row of the ROI). Segments are ``[x1, y1, x2, y2]`` with the bottom point
first (``y1 >= y2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lanefollow.config import LaneConfig
from lanefollow.preprocess import Prepared

Segment = tuple[float, float, float, float]


@dataclass(frozen=True)
class Candidates:
    """Arrays of equal length: ``angle`` (rad), ``x_ref`` (px at ``y_ref``), ``weight``."""

    angle: np.ndarray
    x_ref: np.ndarray
    weight: np.ndarray
    y_ref: float

    def __len__(self) -> int:
        return int(self.angle.size)

    def take(self, idx: np.ndarray) -> Candidates:
        return Candidates(self.angle[idx], self.x_ref[idx], self.weight[idx], self.y_ref)

    def x_at(self, y: float | np.ndarray) -> np.ndarray:
        return self.x_ref - (np.asarray(y, dtype=np.float64) - self.y_ref) * np.tan(self.angle)


def empty_candidates(y_ref: float) -> Candidates:
    z = np.zeros(0)
    return Candidates(z, z, z, y_ref)


def hough_candidates(prep: Prepared, cfg: LaneConfig) -> Candidates:
    """Lines of the ROI's edge map in full-image coordinates, strongest first."""
    edges = prep.edges
    s = prep.scale
    y_ref = prep.y0 + prep.marks.shape[0] - 1.0
    roi_h = edges.shape[0]
    theta_step = math.radians(cfg.hough_theta_deg)
    votes = max(5, int(round(cfg.hough_votes * roi_h)))
    if cfg.hough == "standard":
        # one call per side, each over its own angle band only: the vote budget is not spent on
        # near-horizontal clutter, and each side keeps its own strongest lines
        lo = math.radians(max(0.0, min(cfg.angle_max[0], cfg.vertical_band_deg) - 1.0))
        hi = math.radians(min(89.0, cfg.angle_max[1] + 1.0))
        # ... and over its own part of the ROI only (``hough_side_extent`` of the width from its
        # own border): a boundary lies mostly in its own half, so the other half's edges (kerbs,
        # grass, the other boundary) neither use up its line budget nor cost accumulator time
        w_e = edges.shape[1]
        cut = int(round(min(1.0, max(0.5, cfg.hough_side_extent)) * w_e))
        parts = []
        for t0, t1, c0, c1 in ((lo, hi, 0, cut), (math.pi - hi, math.pi - lo, w_e - cut, w_e)):
            out = cv2.HoughLines(edges[:, c0:c1], cfg.hough_rho, theta_step, votes,
                                 min_theta=t0, max_theta=t1)
            if out is not None and len(out):
                out = out.reshape(-1, 2)[: cfg.hough_max_lines]
                rank = np.linspace(1.0, 0.5, len(out))
                parts.append(np.column_stack([out.astype(np.float64), rank,
                                              np.full(len(out), float(c0))]))
        if not parts:
            return empty_candidates(y_ref)
        allp = np.vstack(parts)
        return _polar_candidates(prep, allp[:, 0], allp[:, 1], allp[:, 3], y_ref, allp[:, 2])
    segs = cv2.HoughLinesP(edges, cfg.hough_rho, theta_step, votes,
                           minLineLength=max(3.0, cfg.hough_min_length * roi_h),
                           maxLineGap=max(1.0, cfg.hough_max_gap * roi_h))
    if segs is None or len(segs) == 0:
        return empty_candidates(y_ref)
    segs = segs.reshape(-1, 4).astype(np.float64)[: cfg.hough_max_lines]
    x1, y1, x2, y2 = (segs[:, 0] / s + prep.x0, segs[:, 1] / s + prep.y0,
                      segs[:, 2] / s + prep.x0, segs[:, 3] / s + prep.y0)
    swap = y2 > y1
    xb, yb = np.where(swap, x2, x1), np.where(swap, y2, y1)
    xt, yt = np.where(swap, x1, x2), np.where(swap, y1, y2)
    dy = yb - yt
    keep = dy > 0.03 * np.hypot(xt - xb, dy)
    xb, yb, xt, yt, dy = xb[keep], yb[keep], xt[keep], yt[keep], dy[keep]
    angle = np.arctan2(xt - xb, dy)
    x_ref = xb - (y_ref - yb) * np.tan(angle)
    weight = np.hypot(xt - xb, dy)
    return Candidates(angle, x_ref, weight / max(float(weight.max(initial=1.0)), 1e-9), y_ref)


def border_candidates(prep: Prepared, cfg: LaneConfig, side: int, extent: float, votes: float,
                      max_lines: int) -> Candidates:
    """Lines of one side's boundary slope sign (+1 left, -1 right) in the outer ``extent`` of
    the ROI's width from that side's border, with ``votes`` (fraction of the ROI height) as the
    vote threshold: short pieces near the border (the far part of a bend leaving the image at
    its side edge) that rank too low among the whole ROI's lines. Strongest first."""
    edges = prep.edges
    y_ref = prep.y0 + prep.marks.shape[0] - 1.0
    h_e, w_e = edges.shape
    cw = max(8, min(w_e, int(round(extent * w_e))))
    c0 = 0 if side > 0 else w_e - cw
    lo = math.radians(max(0.0, cfg.angle_max[0] - 1.0))
    hi = math.radians(min(89.0, cfg.angle_max[1] + 1.0))
    t0, t1 = (lo, hi) if side > 0 else (math.pi - hi, math.pi - lo)
    out = cv2.HoughLines(edges[:, c0:c0 + cw], cfg.hough_rho, math.radians(cfg.hough_theta_deg),
                         max(5, int(round(votes * h_e))), min_theta=t0, max_theta=t1)
    if out is None or not len(out):
        return empty_candidates(y_ref)
    out = out.reshape(-1, 2)[:max_lines].astype(np.float64)
    return _polar_candidates(prep, out[:, 0], out[:, 1], np.full(len(out), float(c0)), y_ref)


def _polar_candidates(prep: Prepared, rho: np.ndarray, theta: np.ndarray, col0: np.ndarray,
                      y_ref: float, weight: np.ndarray | None = None) -> Candidates:
    """Candidates from standard-Hough lines (rho, theta) found in edge-image columns starting at
    ``col0``; ``weight`` None: ranked 1 .. 0.5 in the order given (after filtering)."""
    s = prep.scale
    c = np.cos(theta)
    keep = np.abs(c) > 0.03  # near-horizontal lines are never lane boundaries
    rho, theta, c, col0 = rho[keep], theta[keep], c[keep], col0[keep]
    angle = np.where(theta < math.pi / 2, theta, theta - math.pi)
    # (x - x0 - c0) s cos(t) + (y - y0) s sin(t) = rho  ->  x at y_ref
    x_ref = prep.x0 + col0 / s + (rho / s - (y_ref - prep.y0) * np.sin(theta)) / c
    weight = np.linspace(1.0, 0.5, len(angle)) if weight is None else weight[keep]
    return Candidates(angle, x_ref, weight, y_ref)


def clip_line(angle: float, x_ref: float, y_ref: float, box: tuple[float, float, float, float],
              ) -> Segment | None:
    """The part of a line inside ``box`` = (x0, y0, x1, y1), bottom point first, or None."""
    bx0, by0, bx1, by1 = box
    t = math.tan(angle)
    # param by y: x(y) = x_ref - (y - y_ref) t
    ya, yb = by1, by0  # bottom, top
    if abs(t) > 1e-9:
        # rows where x is inside [bx0, bx1]
        ylo = y_ref + (x_ref - bx1) / t
        yhi = y_ref + (x_ref - bx0) / t
        lo, hi = min(ylo, yhi), max(ylo, yhi)
        ya, yb = min(ya, hi), max(yb, lo)
    elif not bx0 <= x_ref <= bx1:
        return None
    if ya - yb < 1e-6:
        return None
    return (x_ref - (ya - y_ref) * t, ya, x_ref - (yb - y_ref) * t, yb)


def clip_lines(angle: np.ndarray, x_ref: np.ndarray, y_ref: float,
               box: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`clip_line`: (N, 4) segments (bottom first) and a validity mask."""
    bx0, by0, bx1, by1 = box
    t = np.tan(angle)
    safe = np.where(np.abs(t) > 1e-9, t, 1e-9)
    ylo = y_ref + (x_ref - bx1) / safe
    yhi = y_ref + (x_ref - bx0) / safe
    ya = np.minimum(by1, np.maximum(ylo, yhi))
    yb = np.maximum(by0, np.minimum(ylo, yhi))
    ok = ya - yb > 1e-6
    segs = np.column_stack([x_ref - (ya - y_ref) * t, ya, x_ref - (yb - y_ref) * t, yb])
    return segs, ok


def fractions_in_half(segs: np.ndarray, width: float, side: str) -> np.ndarray:
    """Fraction of each (N, 4) segment's length lying in the left (``side='left'``) or right
    half of the image."""
    x1, x2 = segs[:, 0], segs[:, 2]
    mid = (width - 1) / 2.0
    dx = x2 - x1
    with np.errstate(all="ignore"):
        u = np.clip(np.where(np.abs(dx) > 1e-12, (mid - x1) / dx, 0.0), 0.0, 1.0)
    left = np.where(x1 < mid, u, 1.0 - u)
    left = np.where((x1 < mid) & (x2 < mid), 1.0, left)
    left = np.where((x1 >= mid) & (x2 >= mid), 0.0, left)
    return left if side == "left" else 1.0 - left


def segment_x_at(seg: Segment, y: float) -> float:
    x1, y1, x2, y2 = seg
    if abs(y1 - y2) < 1e-12:
        return x1
    return x1 + (y - y1) * (x2 - x1) / (y2 - y1)


def segment_y_at(seg: Segment, x: float) -> float:
    """Row where the (extended) segment meets column ``x`` (inf for a vertical segment)."""
    x1, y1, x2, y2 = seg
    if abs(x2 - x1) < 1e-12:
        return math.inf
    return y1 + (x - x1) * (y2 - y1) / (x2 - x1)


def line_intersection(a: Segment, b: Segment) -> tuple[float, float] | None:
    """Intersection of the two (extended) lines, None when parallel."""
    x1, y1, x2, y2 = a
    x3, y3, x4, y4 = b
    d = (x1 - x2) * (y3 - y4) - (y1 - y2) * (x3 - x4)
    if abs(d) < 1e-9:
        return None
    p = x1 * y2 - y1 * x2
    q = x3 * y4 - y3 * x4
    return ((p * (x3 - x4) - (x1 - x2) * q) / d, (p * (y3 - y4) - (y1 - y2) * q) / d)


def point_line_distance(px: np.ndarray, py: np.ndarray, seg: Segment) -> np.ndarray:
    """Perpendicular distance of points to the infinite line through ``seg``."""
    x1, y1, x2, y2 = seg
    a, b = y2 - y1, x1 - x2
    c = -(a * x1 + b * y1)
    n = math.hypot(a, b)
    if n < 1e-12:
        return np.hypot(np.asarray(px) - x1, np.asarray(py) - y1)
    return np.abs(a * np.asarray(px) + b * np.asarray(py) + c) / n

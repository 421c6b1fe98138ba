"""Exact image geometry of straight lane boundaries seen by a pinhole camera over flat ground.

Used for the constant of the theta1 + theta2 rule (from the camera height and the lane width),
for tests with known answers, and for the expected slopes of a preset.
"""

from __future__ import annotations

import math

import numpy as np

from lanefollow.config import LaneConfig
from lanefollow.lines import Segment, clip_line


def camera_of(cfg: LaneConfig, camera: object | None = None) -> tuple[float, float, float, float,
                                                                     int, int]:
    """(fx, fy, cx, cy, width, height): the source's camera when given, else the nominal one."""
    if camera is not None and all(hasattr(camera, k) for k in ("fx", "fy", "cx", "cy")):
        c = camera
        return (float(c.fx), float(c.fy), float(c.cx), float(c.cy),  # type: ignore[attr-defined]
                int(c.width), int(c.height))  # type: ignore[attr-defined]
    fx, fy, cx, cy = cfg.intrinsics()
    return fx, fy, cx, cy, cfg.width, cfg.height


def project_ground_line(lateral_m: float, cam: tuple[float, float, float, float, int, int],
                        height_m: float, pitch_deg: float, yaw_deg: float = 0.0) -> Segment:
    """Image line of the ground line ``lateral_m`` to the LEFT of the camera (negative: right),
    parallel to the lane, for a camera ``height_m`` above the ground, pitched DOWN by
    ``pitch_deg`` and yawed to the RIGHT of the lane direction by ``yaw_deg``.

    Returned as two image points (near, far) on the line (not clipped to the image)."""
    fx, fy, cx, cy, _, _ = cam
    p, y = math.radians(pitch_deg), math.radians(yaw_deg)
    pts = []
    for along in (0.8, 40.0):
        # lane frame: X forward along the lane, Y left; rotate into the kart body (yawed right)
        bx = along * math.cos(y) - lateral_m * math.sin(y)
        by = along * math.sin(y) + lateral_m * math.cos(y)
        # optical frame before pitch: x right, y down, z forward
        xc, yc, zc = -by, height_m, bx
        y2 = yc * math.cos(p) - zc * math.sin(p)
        z2 = yc * math.sin(p) + zc * math.cos(p)
        if z2 <= 1e-6:
            raise ValueError("ground line point behind the camera")
        pts.append((cx + fx * xc / z2, cy + fy * y2 / z2))
    (u1, v1), (u2, v2) = pts
    return (u1, v1, u2, v2)


def lane_lines(cfg: LaneConfig, offset_cm: float = 0.0, yaw_deg: float = 0.0,
               camera: object | None = None) -> tuple[Segment, Segment]:
    """(left, right) image lines of the ego lane with the kart ``offset_cm`` RIGHT of the lane
    centre and yawed ``yaw_deg`` right of the lane direction."""
    cam = camera_of(cfg, camera)
    h = cfg.camera_height_cm / 100.0
    half = cfg.lane_width_cm / 200.0
    off = offset_cm / 100.0
    left = project_ground_line(half + off, cam, h, cfg.pitch_deg, yaw_deg)
    right = project_ground_line(-(half - off), cam, h, cfg.pitch_deg, yaw_deg)
    return left, right


def clip_to_image(seg: Segment, width: int, height: int, top: float = 0.0) -> Segment | None:
    """The part of an infinite image line inside the image (rows >= ``top``), bottom first."""
    x1, y1, x2, y2 = seg
    if y1 < y2:
        x1, y1, x2, y2 = x2, y2, x1, y1
    if y1 - y2 < 1e-9:
        return None
    angle = math.atan2(x2 - x1, y1 - y2)
    x_ref = x1 + (height - 1 - y1) * (x2 - x1) / (y2 - y1)
    return clip_line(angle, x_ref, height - 1.0, (0.0, top, width - 1.0, height - 1.0))


def horizon_row(cfg: LaneConfig, camera: object | None = None) -> float:
    fx, fy, cx, cy, _, _ = camera_of(cfg, camera)
    return cy - fy * math.tan(math.radians(cfg.pitch_deg))


def render_lane_image(cfg: LaneConfig, offset_cm: float = 0.0, yaw_deg: float = 0.0,
                      line_px: int = 7, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """A plain synthetic image (dark ground, two bright lane lines) for tests without the
    renderer. Exact geometry, no texture."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((cfg.height, cfg.width, 3), 60, np.uint8)
    top = horizon_row(cfg) + 3.0
    img[: max(0, int(top))] = 150
    for seg in lane_lines(cfg, offset_cm, yaw_deg):
        s = clip_to_image(seg, cfg.width, cfg.height, top)
        if s is None:
            continue
        p1 = (int(round(s[0] * 16)), int(round(s[1] * 16)))
        p2 = (int(round(s[2] * 16)), int(round(s[3] * 16)))
        cv2.line(img, p1, p2, (235, 235, 235), line_px, cv2.LINE_AA, shift=4)
    if noise > 0:
        img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    return img


def pixel_to_ground(u: float, v: float, cam: tuple[float, float, float, float, int, int],
                    height_m: float, pitch_deg: float) -> tuple[float, float] | None:
    """(forward, left) metres of the ground point seen at pixel (u, v), None above the horizon."""
    fx, fy, cx, cy, _, _ = cam
    p = math.radians(pitch_deg)
    x, y, z = (u - cx) / fx, (v - cy) / fy, 1.0
    # undo the pitch (inverse of the rotation in project_ground_line)
    yc = y * math.cos(p) + z * math.sin(p)
    zc = -y * math.sin(p) + z * math.cos(p)
    if yc <= 1e-9:
        return None
    s = height_m / yc
    return zc * s, -x * s


def missing_angle_from_width(theta_seen: float, side_seen: str, cfg: LaneConfig,
                             camera: object | None = None) -> float | None:
    """theta of the unseen boundary from the seen one, using that the two boundaries are a lane
    width apart: the seen line's crossing with its image side is back-projected to the ground
    (camera height and pitch known), giving its lateral distance d; the other boundary is at
    lane_width - d. Exact for a kart heading along a straight lane; None if not computable."""
    from lanefollow.steer import intercept_angle

    cam = camera_of(cfg, camera)
    _, _, _, _, w, h = cam
    u = 0.0 if side_seen == "left" else w - 1.0
    v = (h - 1.0) - math.tan(math.radians(theta_seen)) * (w - 1) / 2.0
    g = pixel_to_ground(u, v, cam, cfg.camera_height_cm / 100.0, cfg.pitch_deg)
    if g is None:
        return None
    d_seen = abs(g[1])
    d_other = cfg.lane_width_cm / 100.0 - d_seen
    if d_other <= 0.02:
        return None
    lateral = -d_other if side_seen == "left" else d_other
    seg = project_ground_line(lateral, cam, cfg.camera_height_cm / 100.0, cfg.pitch_deg)
    return intercept_angle(seg, w, h, "right" if side_seen == "left" else "left")


def lane_width_ratio(left: Segment, right: Segment, cfg: LaneConfig, width: int, height: int,
                     ) -> float | None:
    """Ground distance between the two boundaries over the lane width (1 = as expected), both
    taken at the lowest image row both segments cover (so the same distance ahead); None if
    they share fewer than 20 rows or the row is above the horizon."""
    fx, fy, cx, cy, w0, h0 = camera_of(cfg)
    sx, sy = width / w0, height / h0
    cam = (fx * sx, fy * sy, cx * sx, cy * sy, width, height)
    lo, hi = max(left[3], right[3]), min(left[1], right[1])
    if hi - lo < 20.0:
        return None  # no common rows: one is a far piece (of a bend), not comparable
    v = hi
    pts = []
    for seg in (left, right):
        x1, y1, x2, y2 = seg
        if abs(y1 - y2) < 1e-9:
            return None
        u = x1 + (v - y1) * (x2 - x1) / (y2 - y1)
        g = pixel_to_ground(u, v, cam, cfg.camera_height_cm / 100.0, cfg.pitch_deg)
        if g is None:
            return None
        pts.append(g[1])
    return (pts[0] - pts[1]) / (cfg.lane_width_cm / 100.0)


HORIZON_WIDTH = 640       # the estimate runs on the image scaled to at most this width
HORIZON_ANGLES = (15.0, 82.0)   # line angles from the vertical that can be lane sides (deg)


def vanishing_row(image: np.ndarray, top: float = 0.2) -> float | None:
    """Row of the lanes' vanishing point as a fraction of the image height, from the image
    alone (no camera model): line segments of the lower ``1 - top`` of the image
    (HoughLinesP on Canny edges of the image scaled to ``HORIZON_WIDTH``) leaning either way
    by ``HORIZON_ANGLES``; every pair of a left-leaning and a right-leaning segment that meets
    above both of them, inside the middle 80 % of the columns, votes for its crossing row
    (weight: the product of the lengths); the weighted median. None when no pair meets.
    Measured: Udacity P1 0.55-0.58 (its road preset says 0.6), TuSimple 0.30-0.34, rendered
    UTrack / circuit 0.42-0.45 (the kart camera model: 0.44), granite tubs 0.34-0.38."""
    import cv2

    h, w = image.shape[:2]
    s = HORIZON_WIDTH / w if w > HORIZON_WIDTH else 1.0
    g = image.min(axis=2) if image.ndim == 3 else image
    if g.dtype != np.uint8:
        g = np.clip(g, 0, 255).astype(np.uint8)
    if s != 1.0:
        g = cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    hh, ww = g.shape
    y0 = int(top * hh)
    e = cv2.Canny(cv2.GaussianBlur(g[y0:], (5, 5), 0), 50, 150)
    segs = cv2.HoughLinesP(e, 1, math.pi / 180, 20, minLineLength=0.05 * ww,
                           maxLineGap=max(1.0, 0.01 * ww))
    if segs is None or not len(segs):
        return None
    x1, y1, x2, y2 = segs.reshape(-1, 4).astype(np.float64).T
    y1, y2 = y1 + y0, y2 + y0
    sw = y2 > y1
    xb, yb = np.where(sw, x2, x1), np.where(sw, y2, y1)
    xt, yt = np.where(sw, x1, x2), np.where(sw, y1, y2)
    ang = np.degrees(np.arctan2(xt - xb, yb - yt))
    length = np.hypot(xt - xb, yb - yt)
    ok = (np.abs(ang) >= HORIZON_ANGLES[0]) & (np.abs(ang) <= HORIZON_ANGLES[1])
    lft, rgt = np.flatnonzero(ok & (ang > 0)), np.flatnonzero(ok & (ang < 0))
    if not lft.size or not rgt.size:
        return None
    a = np.tan(np.radians(ang))                  # x = xb + (yb - y) a
    i, j = (v.ravel() for v in np.meshgrid(lft, rgt, indexing="ij"))
    with np.errstate(all="ignore"):
        y = (xb[j] - xb[i] + yb[j] * a[j] - yb[i] * a[i]) / (a[j] - a[i])
    x = xb[i] + (yb[i] - y) * a[i]
    keep = (np.isfinite(y) & (x >= 0.1 * ww) & (x <= 0.9 * ww) & (y >= 0)
            & (y <= np.minimum(yt[i], yt[j]) + 2.0))
    if not keep.any():
        return None
    ys, wts = y[keep], (length[i] * length[j])[keep]
    o = np.argsort(ys)
    c = np.cumsum(wts[o])
    return float(ys[o][int(np.searchsorted(c, 0.5 * c[-1]))] / hh)

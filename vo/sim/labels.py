"""Ground-truth lane labels (``kartvo-lane-labels/1``) by projecting the painted lines' 3-D centre.

Rule for one ego-lane boundary in one image (documented in datasets/kart_sample/CARD.md too):

1. The boundary's centre line (z = 0, at the boundary's lateral position) is sampled every 5 mm
   from 2 m behind to ``LABEL_RANGE_H`` camera heights ahead of the kart, in the direction of
   travel. Points in front of the camera, inside the image and painted (not inside a flat
   crossing) are kept.
2. From the kept point nearest to the camera, within its contiguous visible run (a crossing
   interrupts the paint), the segment grows first away from the kart, then back towards it, for
   as long as every point in between stays within ``STRAIGHT_TOL_PX`` of the chord (the near,
   near-straight part of a curve).
3. An end where the painted line leaves the image is moved onto the image border. Endpoints
   are ordered bottom point first (y1 >= y2).
4. ``null`` when fewer than two points are visible or the segment is shorter than
   ``MIN_LABEL_FRAC`` of the image height (24 px at 480) or 8 px: a sliver at the image corner
   spans too few rows to give a direction, which is the "not measurable" of the real-data
   labelling rule (../shared/data/lanes_udacity_p1/LABELS.md).
"""

from __future__ import annotations

import numpy as np

from vo.camera import PinholeCamera
from vo.sim.track import Track

LABEL_STEP = 0.005
LABEL_RANGE_H = 40.0     # segment top at most this many camera heights ahead (7.6 m at 19 cm)
STRAIGHT_TOL_PX = 0.5
MIN_LABEL_FRAC = 0.05    # shortest labelled segment, as a fraction of the image height


def boundary_s_d(track: Track, s: float, sigma: int, lane: int, side: str,
                 back: float = 2.0, ahead: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Samples (s, d) of the ego lane's ``side`` ('left'/'right' as the driver sees it)."""
    u = np.arange(-back, ahead, LABEL_STEP)
    ss = s + sigma * u
    w = track.width_at(ss)
    lw = w / track.lanes
    c = w / 2 - (lane - 0.5) * lw
    sgn = 1.0 if side == "left" else -1.0
    return ss, c + sgn * sigma * lw / 2


def _inside(uv: np.ndarray, cam: PinholeCamera) -> np.ndarray:
    return ((uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] >= 0)
            & (uv[:, 1] <= cam.height - 1))


def project_world(T_wc: np.ndarray, cam: PinholeCamera, pts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depth (N,) of world points (N, 3) for camera-to-world ``T_wc``."""
    R, C = T_wc[:3, :3], T_wc[:3, 3]
    pc = (pts - C) @ R
    z = pc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = np.column_stack((cam.fx * pc[:, 0] / zs + cam.cx, cam.fy * pc[:, 1] / zs + cam.cy))
    return uv, z


def _extend_to_border(p0: np.ndarray, p1: np.ndarray, cam: PinholeCamera, max_px: float
                      ) -> np.ndarray:
    """Move ``p0`` away from ``p1`` along their line to the image border if within ``max_px``."""
    d = p0 - p1
    n = np.linalg.norm(d)
    if n < 1e-9:
        return p0
    d = d / n
    best = None
    for axis, lim in ((0, 0.0), (0, cam.width - 1.0), (1, 0.0), (1, cam.height - 1.0)):
        if abs(d[axis]) < 1e-12:
            continue
        lam = (lim - p0[axis]) / d[axis]
        if 0 <= lam <= max_px:
            q = p0 + lam * d
            o = 1 - axis
            hi = cam.width - 1.0 if o == 0 else cam.height - 1.0
            if -1e-6 <= q[o] <= hi + 1e-6 and (best is None or lam < best[0]):
                best = (lam, q)
    return p0 if best is None else best[1]


def label_segment(track: Track, world_painted, T_wc: np.ndarray, cam: PinholeCamera,
                  s: float, sigma: int, lane: int, side: str
                  ) -> list[float] | None:
    """The label ``[x1, y1, x2, y2]`` (bottom first) of one boundary, or None."""
    h = float(T_wc[2, 3])
    ahead = LABEL_RANGE_H * max(h, 0.05)
    ss, dd = boundary_s_d(track, s, sigma, lane, side, ahead=ahead + 2.0)
    xy = track.point(ss, dd)
    pts = np.column_stack((xy, np.zeros(len(xy))))
    uv, z = project_world(T_wc, cam, pts)
    ground = np.hypot(xy[:, 0] - T_wc[0, 3], xy[:, 1] - T_wc[1, 3])
    ok = (z > 0.02) & _inside(uv, cam) & (ground <= ahead) & world_painted(xy)
    idx = np.nonzero(ok)[0]
    if len(idx) < 2:
        return None
    # the contiguous visible run through the visible point nearest to the camera
    i0 = int(idx[np.argmin(ground[idx])])
    gaps = np.nonzero(np.diff(idx) > 1)[0]
    starts = np.concatenate(([0], gaps + 1))
    ends = np.concatenate((gaps, [len(idx) - 1]))
    k = int(np.searchsorted(idx[starts], i0, side="right") - 1)
    run = idx[starts[k]:ends[k] + 1]
    if len(run) < 2:
        return None
    P = uv[run]
    c = int(np.searchsorted(run, i0))

    def dev(lo: int, hi: int) -> float:
        if hi - lo < 2:
            return 0.0
        a, b = P[lo], P[hi]
        ab = b - a
        L = np.hypot(*ab)
        if L < 1e-9:
            return 0.0
        q = P[lo + 1:hi] - a
        return float(np.max(np.abs(q[:, 0] * ab[1] - q[:, 1] * ab[0]) / L))

    def grow(fixed: int, far: int) -> int:
        """The end between ``fixed`` and ``far`` farthest from ``fixed`` keeping the chord."""
        if dev(*sorted((fixed, far))) <= STRAIGHT_TOL_PX:
            return far
        good, bad = fixed, far
        while abs(bad - good) > 1:  # the deviation grows with the length along a curve
            mid = (good + bad) // 2
            if dev(*sorted((fixed, mid))) <= STRAIGHT_TOL_PX:
                good = mid
            else:
                bad = mid
        return good

    j1 = grow(c, len(P) - 1)
    j0 = grow(j1, 0)
    if j1 - j0 < 1:
        return None
    ends_ = []
    for j, nb, outer in ((j0, j1, run[j0] - 1), (j1, j0, run[j1] + 1)):
        pt = P[j].copy()
        # a run that stops at the image border: move the end onto the border
        if (0 <= outer < len(uv) and j in (0, len(P) - 1) and z[outer] > 0.02
                and not _inside(uv[outer:outer + 1], cam)[0]):
            pt = _extend_to_border(pt, P[nb], cam, max_px=float(np.hypot(*(uv[outer] - pt))) + 1.0)
        ends_.append(pt)
    a, b = ends_
    if np.hypot(*(b - a)) < max(8.0, MIN_LABEL_FRAC * cam.height):
        return None
    if a[1] < b[1]:
        a, b = b, a
    return [round(float(a[0]), 2), round(float(a[1]), 2), round(float(b[0]), 2),
            round(float(b[1]), 2)]

"""The synthetic world around a track: a top-down ground atlas and textured vertical walls.

* Ground: a BGR atlas at ``GROUND_RES`` (2 cm) covering everything inside the outer wall, with
  the track surface, painted 5 cm lane lines (area-antialiased, so the rendered line's centroid is
  the geometric line centre), kerbs, tyre marks, stains and hard shadows baked in; plus a tileable
  grey grain at 2.5 mm multiplied on near the camera (asphalt grain for feature tracking).
* Walls: closed polylines (an outer wall ``outer_gap_m`` beyond the road, walls around every
  enclosed infield ``inner_gap_m`` from the road, and poles beside the track), each a vertical
  surface from z = 0 to the facade's outline, textured from one wall atlas addressed by
  (arc length along the wall, height). Facades change every 4–12 m (seeded), so places differ.

Everything is built once per (track, seed, nuisances) and cached in-process.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial import cKDTree

from vo.sim.facades import SKY
from vo.sim.nuisances import Nuisances, sun_direction
from vo.sim.textures import colour, mip_levels, tileable_grain, value_noise
from vo.sim.track import Track, load_track
from vo.sim.walls import Walls, build_walls, wall_loops

GROUND_RES = 0.02   # m per ground-atlas pixel
COARSE = 5          # the (s, d) fields are computed at GROUND_RES * COARSE and upsampled
DETAIL_RES = 0.0025  # m per grain-texture pixel
DETAIL_SIZE = 1024
WHITE = np.array([238, 240, 240], np.float32)


@dataclass
class World:
    track: Track
    seed: int
    nuisances: Nuisances
    ground: list[np.ndarray]       # mip levels of the BGR ground atlas
    x0: float                      # world x of ground column 0 (pixel centre)
    y1: float                      # world y of ground row 0 (pixel centre)
    detail: list[np.ndarray]       # mip levels of the grey grain tile
    walls: Walls
    wall_atlas: np.ndarray         # BGR, rows = ZMAX / WALL_RES, row 0 at z = ZMAX
    crossings: np.ndarray          # (C, 3) x, y, radius of flat crossings (no lane lines inside)
    sun: np.ndarray                # unit vector towards the sun

    @property
    def sky(self) -> np.ndarray:
        return SKY

    def ground_A(self, level: int = 0) -> np.ndarray:  # noqa: N802
        """3×3 map from level-``level`` ground-atlas pixels (col, row, 1) to world (x, y, 1)."""
        f = 2 ** level
        r = GROUND_RES * f
        off = (f - 1) / 2 * GROUND_RES
        return np.array([[r, 0, self.x0 + off], [0, -r, self.y1 - off], [0, 0, 1.0]])

    def painted(self, xy: np.ndarray) -> np.ndarray:
        """False where a lane line is interrupted (inside a flat crossing)."""
        ok = np.ones(len(xy), bool)
        for cx, cy, r in self.crossings:
            ok &= np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) > r
        return ok


# ---- ground ------------------------------------------------------------------------------------

def _crossings(track: Track) -> np.ndarray:
    """Points where the centre line meets an earlier part of itself (flat crossings)."""
    step = max(1, int(round(0.1 / track.ds)))
    pts = track.xy[::step]
    s = np.arange(len(pts)) * step * track.ds
    tree = cKDTree(pts)
    wmax = float(track.width.max())
    pairs = tree.query_pairs(r=0.2)
    found = []
    for i, j in pairs:
        ds_ = abs(s[i] - s[j])
        if min(ds_, track.length - ds_) > 4 * wmax:
            c = (pts[i] + pts[j]) / 2
            if all(np.hypot(*(c - f[:2])) > 2 * wmax for f in found):
                found.append(np.array([c[0], c[1], 0.85 * wmax]))
    return np.array(found).reshape(-1, 3)


def _draw_polys(mask: np.ndarray, polys: list[np.ndarray], x0: float, y1: float) -> None:
    for p in polys:
        q = np.column_stack(((p[:, 0] - x0) / GROUND_RES, (y1 - p[:, 1]) / GROUND_RES))
        cv2.fillConvexPoly(mask, np.round(q * 8).astype(np.int32), 1.0, cv2.LINE_AA, 3)


MARK_COLOURS = ((40, 210, 240), (200, 120, 30), (60, 170, 60), (238, 240, 240), (40, 40, 45))


def _px(p: np.ndarray, x0: float, y1: float) -> np.ndarray:
    """World xy (N, 2) → ground-atlas pixel coordinates with 3 fractional bits (for cv2 shift)."""
    q = np.column_stack(((p[:, 0] - x0) / GROUND_RES, (y1 - p[:, 1]) / GROUND_RES))
    return np.round(q * 8).astype(np.int32)


def _paint_marks(img: np.ndarray, track: Track, rng: np.random.Generator, x0: float,
                 y1: float) -> None:
    for lane in range(1, track.lanes + 1):
        s = float(rng.uniform(0, 3))
        while s < track.length:
            s += float(rng.uniform(2.0, 5.0))
            sa = np.array(s)
            w = float(track.width_at(sa))
            lw = w / track.lanes
            dc = w / 2 - (lane - 0.5) * lw + float(rng.uniform(-0.2, 0.2)) * lw
            th = float(track.heading_at(sa))
            t, nrm = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
            c = track.point(sa, np.array(dc))
            col = tuple(float(v) for v in MARK_COLOURS[int(rng.integers(0, len(MARK_COLOURS)))])
            kind = int(rng.integers(0, 4))
            a, b = float(rng.uniform(0.05, 0.12)), float(rng.uniform(0.12, 0.3))
            if kind == 0:    # bar across the lane
                poly = [c - a * t - b * nrm, c + a * t - b * nrm, c + a * t + b * nrm,
                        c - a * t + b * nrm]
            elif kind == 1:  # triangle
                poly = [c - b * t - b * nrm, c - b * t + b * nrm, c + b * t]
            elif kind == 2:  # chevron (two triangles)
                poly = [c - a * t - b * nrm, c + b * t, c - a * t + b * nrm, c + (b - a) * t]
            else:            # dot pair
                for k in (-1, 1):
                    q = _px((c + k * b * nrm)[None], x0, y1)[0]
                    cv2.circle(img, (int(q[0]), int(q[1])), int(8 * a / GROUND_RES), col, -1,
                               cv2.LINE_AA, 3)
                continue
            pts = _px(np.array(poly), x0, y1)
            if kind == 2:
                cv2.fillPoly(img, [pts], col, cv2.LINE_AA, 3)
            else:
                cv2.fillConvexPoly(img, pts, col, cv2.LINE_AA, 3)
    # debris: leaves, grit and paint specks, a few per square metre over road and verges
    n = int(track.length * float(track.width.mean() + 2.0) * 3)
    ss = rng.uniform(0, track.length, n)
    dd = rng.uniform(-0.5, 0.5, n) * (track.width_at(ss) + 2.0)
    q = _px(track.point(ss, dd), x0, y1)
    rad = (rng.uniform(0.01, 0.035, n) / GROUND_RES * 8).astype(int)
    shade = rng.uniform(0.25, 1.6, n)
    for (u, v), r, k in zip(q, rad, shade, strict=True):
        px = img[min(max(v >> 3, 0), img.shape[0] - 1), min(max(u >> 3, 0), img.shape[1] - 1)]
        cv2.circle(img, (int(u), int(v)), int(r), tuple(float(x) for x in px * k), -1,
                   cv2.LINE_AA, 3)


def build_world(track: Track, seed: int, n: Nuisances) -> World:
    rng = np.random.default_rng([seed, 1234])
    crossings = _crossings(track)
    # coarse (s, d, w) fields on a grid covering the track plus the outer gap
    sur = track.spec.get("surroundings", {})
    margin = float(sur.get("outer_gap_m", 5.0)) + float(track.width.max()) / 2 + 2.0
    lo, hi = track.xy.min(0) - margin, track.xy.max(0) + margin
    cres = GROUND_RES * COARSE
    cw, ch = int(np.ceil((hi[0] - lo[0]) / cres)), int(np.ceil((hi[1] - lo[1]) / cres))
    fx0, fy1 = lo[0] + (COARSE - 1) / 2 * GROUND_RES, hi[1] - (COARSE - 1) / 2 * GROUND_RES
    gx, gy = np.meshgrid(fx0 + np.arange(cw) * cres, fy1 - np.arange(ch) * cres)
    s_c, d_c = track.nearest_s(np.column_stack((gx.ravel(), gy.ravel())))
    s_c, d_c = s_c.reshape(ch, cw), d_c.reshape(ch, cw)
    w_c = track.width_at(s_c)
    k_c = track.curvature_at(s_c)
    walls, wall_atlas = build_walls(wall_loops(track, fx0, fy1, cres, d_c, w_c, rng), rng)
    sun = sun_direction(n)

    # full-resolution fields
    W, H = cw * COARSE, ch * COARSE
    x0, y1 = lo[0], hi[1]

    def up(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)

    d, w, s, kap = up(d_c), up(w_c), up(s_c), up(k_c)
    lw = w / track.lanes
    # surface
    surf = track.spec.get("surface", "asphalt")
    big = value_noise((H, W), 4.0 / GROUND_RES, rng, 3)[..., None]
    mid = value_noise((H, W), 0.5 / GROUND_RES, rng, 2)[..., None]
    grain = (rng.standard_normal((H, W)).astype(np.float32) * 0.04)[..., None]
    road_c = colour(rng, (62, 72, 168) if surf == "tartan" else (84, 86, 88), 6)
    road = road_c * (1 + 0.10 * big + 0.06 * mid + grain)
    inside = d > 0  # left of the file's direction (the infield of the counter-clockwise oval)
    grass = colour(rng, (55, 125, 70), 8) * (1 + 0.18 * big + 0.15 * mid + 2.5 * grain)
    if surf == "tartan":
        pav = colour(rng, (150, 152, 150), 8) * (1 + 0.08 * big + 0.06 * mid + grain)
        joints = (((gxf := np.arange(W)) % 25 == 0)[None, :] | (np.arange(H) % 25 == 0)[:, None])
        del gxf
        pav[joints] *= 0.7
        off = np.where(inside[..., None], grass, pav)
    else:
        gravel = colour(rng, (120, 140, 150), 10) * (1 + 0.1 * big + 4 * grain)
        off = np.where(((mid > 0.25) & (np.abs(kap) > 0.12)[..., None]), gravel, grass)
    cov_road = np.clip((w / 2 - np.abs(d)) / GROUND_RES + 0.5, 0, 1)[..., None]
    img = off * (1 - cov_road) + road * cov_road
    del off, road, grass
    # kerbs
    if n.curbs:
        kerb = track.spec.get("kerb", "")
        kw = 0.10 if kerb == "inner" else 0.25
        for side, on in ((1.0, kerb in ("inner", "both")), (-1.0, kerb == "both")):
            if not on:
                continue
            dd = side * d - w / 2  # distance beyond the road edge on that side
            cov = np.clip(np.minimum(dd, kw - dd) / GROUND_RES + 0.5, 0, 1)
            if kerb == "both":
                cov = cov * (np.abs(kap) > 0.08)
                stripe = (np.floor(s / 0.8) % 2).astype(np.float32)[..., None]
                kc = stripe * np.array([40, 40, 210], np.float32) + (1 - stripe) * WHITE
            else:
                kc = np.array([205, 205, 200], np.float32) * (1 + 0.05 * mid)
            img = img * (1 - cov[..., None]) + kc * cov[..., None]
    # lane lines (area coverage of a box: the centroid is exact)
    q = (w / 2 - d) / lw
    kk = np.clip(np.round(q), 0, track.lanes)
    dist = np.abs(q - kk) * lw
    cov = np.clip((track.line_width / 2 - dist) / GROUND_RES + 0.5, 0, 1)
    if len(crossings):
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        for cx, cy, r in crossings:
            cov *= np.hypot(x0 + xx * GROUND_RES - cx, y1 - yy * GROUND_RES - cy) > r
        del yy, xx
    # start/finish line across the road at s = 0
    sl = np.minimum(s, track.length - s)
    cov = np.maximum(cov, np.clip((track.line_width / 2 - sl) / GROUND_RES + 0.5, 0, 1)
                     * (np.abs(d) < w / 2))
    paint = 1.0 - n.weak_lines
    if n.worn_lines > 0:
        wear = value_noise((H, W), 0.3 / GROUND_RES, rng, 3)
        paint = paint * np.clip(1.0 - n.worn_lines * (0.6 + 0.9 * wear), 0.05, 1.0)
    cov = (cov * paint)[..., None]
    img = img * (1 - cov) + WHITE * (0.95 + 0.05 * mid) * cov
    del cov, q, kk, dist
    # small painted marks inside the lanes (hurdle bars, triangles, chevrons, dots) and debris:
    # distinct, high-contrast features a few metres ahead, different at every place
    _paint_marks(img, track, rng, x0, y1)
    # tyre marks and stains
    dark = np.zeros((H, W), np.float32)
    for _ in range(int(round(n.tyre_marks * track.length / 5.0))):
        s0, ln = rng.uniform(0, track.length), rng.uniform(2.0, 12.0)
        ss = s0 + np.arange(0, ln, 0.1)
        d0 = rng.uniform(-0.45, 0.45) * float(track.width_at(np.array(s0)))
        wig = 0.15 * np.sin(np.linspace(0, rng.uniform(1, 4), len(ss)) + rng.uniform(0, 6))
        val = float(rng.uniform(0.15, 0.45))
        for off_ in (-0.07, 0.07):
            p = track.point(ss, d0 + wig + off_)
            qp = np.column_stack(((p[:, 0] - x0) / GROUND_RES, (y1 - p[:, 1]) / GROUND_RES))
            cv2.polylines(dark, [np.round(qp * 8).astype(np.int32)], False, val,
                          int(rng.integers(1, 3)), cv2.LINE_AA, 3)
    for _ in range(int(track.length / 4)):  # oil stains and patches, on and off the road
        s0 = rng.uniform(0, track.length)
        w0 = float(track.width_at(np.array(s0)))
        c = track.point(np.array(s0), np.array(rng.uniform(-0.6, 0.6) * w0))
        ax = (int(rng.uniform(0.1, 0.6) / GROUND_RES), int(rng.uniform(0.05, 0.3) / GROUND_RES))
        cen = (int((c[0] - x0) / GROUND_RES), int((y1 - c[1]) / GROUND_RES))
        cv2.ellipse(dark, cen, ax, float(rng.uniform(0, 180)), 0, 360,
                    float(rng.uniform(0.08, 0.25)), -1, cv2.LINE_AA)
    for _ in range(int(track.length / 2.5)):  # repair patches: lighter or darker, sharp corners
        s0 = rng.uniform(0, track.length)
        w0 = float(track.width_at(np.array(s0)))
        th = float(track.heading_at(np.array(s0))) + rng.uniform(-0.3, 0.3)
        c = track.point(np.array(s0), np.array(rng.uniform(-0.55, 0.55) * w0))
        a, b = rng.uniform(0.15, 0.8), rng.uniform(0.1, 0.4)
        t, nrm = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        poly = np.array([c - a * t - b * nrm, c + a * t - b * nrm, c + a * t + b * nrm,
                         c - a * t + b * nrm])
        shade = float(rng.choice([-1, 1]) * rng.uniform(0.08, 0.2))
        cv2.fillConvexPoly(dark, _px(poly, x0, y1), shade, cv2.LINE_AA, 3)
    dark = cv2.GaussianBlur(dark, (0, 0), 0.8)
    img *= (1 - np.clip(dark, -0.3, 0.7))[..., None]
    del dark
    # hard shadows of the walls and poles
    if n.shadows > 0 and sun[2] > 0.05:
        sh = np.zeros((H, W), np.float32)
        v = -sun[:2] / np.hypot(*sun[:2]) * (np.hypot(*sun[:2]) / sun[2])
        polys = [np.array([a, b, b + v * t, a + v * t]) for a, b, t in
                 zip(walls.a, walls.b, walls.top, strict=True)]
        _draw_polys(sh, polys, x0, y1)
        sh = cv2.GaussianBlur(sh, (0, 0), 0.7)
        img *= (1 - n.shadows * np.clip(sh, 0, 1))[..., None]
    ground = np.clip(img, 0, 255).astype(np.uint8)
    del img
    detail = mip_levels(tileable_grain(DETAIL_SIZE, rng), 4)
    return World(track=track, seed=seed, nuisances=n, ground=mip_levels(ground, 4), x0=x0,
                 y1=y1, detail=detail, walls=walls, wall_atlas=wall_atlas, crossings=crossings,
                 sun=sun)


@lru_cache(maxsize=4)
def get_world(track: str, seed: int, n: Nuisances) -> World:
    """The cached world of a named track for a seed and nuisance settings."""
    return build_world(load_track(track), seed, n)

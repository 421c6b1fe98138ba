"""Walls, poles and props around the track: closed polylines with a textured facade each, all
in one wall atlas addressed by (arc length along the wall, height).

An outer wall ``outer_gap_m`` beyond the road, a wall around every enclosed infield
``inner_gap_m`` from the road, poles beside the track and small props (crates, cones, barrels,
tyre stacks) just off the road, so that views have close features; facades change every
4–12 m (seeded), so places differ.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.errors import VOError
from vo.sim.facades import KINDS, PROP_KINDS, SKY, facade
from vo.sim.textures import value_noise
from vo.sim.track import Track

WALL_RES = 0.02     # m per wall-atlas pixel
ZMAX = 6.0          # wall atlas height (m); above it is sky


@dataclass
class Walls:
    a: np.ndarray      # (S, 2) segment start (world xy)
    b: np.ndarray      # (S, 2) segment end
    u0: np.ndarray     # (S,) atlas column of the segment start
    du: np.ndarray     # (S,) atlas columns per unit of the segment parameter
    top: np.ndarray    # (S,) facade height (m) for shadows
    prop: np.ndarray   # (S,) bool: a small object (pole, crate …) drawn over the walls behind it


def _contours(mask: np.ndarray, mode: int) -> tuple[list, np.ndarray | None]:
    cs, hier = cv2.findContours(mask.astype(np.uint8), mode, cv2.CHAIN_APPROX_NONE)
    return list(cs), hier


def wall_loops(track: Track, fx0: float, fy1: float, cres: float, d: np.ndarray, w: np.ndarray,
               rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """Closed wall polylines ("wall", "pole" or "prop", world xy) from the coarse lateral field
    ``d`` and road width ``w`` on the grid with origin (``fx0``, ``fy1``) and step ``cres``."""
    sur = track.spec.get("surroundings", {})
    outer_gap = float(sur.get("outer_gap_m", 5.0))
    inner_gap = float(sur.get("inner_gap_m", 2.5))
    road = (np.abs(d) <= w / 2).astype(np.uint8)
    dist = cv2.distanceTransform(1 - road, cv2.DIST_L2, 5) * cres
    loops = []

    def to_world(c: np.ndarray) -> np.ndarray:
        c = c.reshape(-1, 2).astype(np.float64)
        return np.column_stack((fx0 + c[:, 0] * cres, fy1 - c[:, 1] * cres))

    def oriented(p: np.ndarray, ccw: bool) -> np.ndarray:
        # the track must lie to the RIGHT of the wall's direction so that the atlas (and any
        # text on it) reads left-to-right from the track: outer wall clockwise, islands ccw
        area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
        return p if (area > 0) == ccw else p[::-1].copy()

    cs, _ = _contours(dist <= outer_gap, cv2.RETR_EXTERNAL)
    loops += [("wall", oriented(to_world(cv2.approxPolyDP(max(cs, key=len), 1.0, True)), False))]
    cs, hier = _contours(dist <= inner_gap, cv2.RETR_CCOMP)
    if hier is not None:
        for c, h in zip(cs, hier[0], strict=True):
            if h[3] >= 0 and cv2.contourArea(c) * cres * cres > 4.0:  # a hole: enclosed infield
                loops.append(("wall", oriented(to_world(cv2.approxPolyDP(c, 1.0, True)), True)))
    # poles and props (crates, cones, barrels, tyre stacks) beside the track: small closed
    # loops off the road, near the kart, so that the views have close features (parallax)
    def free(c: np.ndarray, clear: float) -> bool:
        """True if ``c`` is at least ``clear`` beyond the road edge of every part of the track."""
        sn, dn = track.nearest_s(c[None])
        return abs(float(dn[0])) > float(track.width_at(sn)[0]) / 2 + clear

    n_poles = int(sur.get("poles", 0))
    gap = float(sur.get("pole_gap_m", 0.8))
    for s in np.sort(rng.uniform(0, track.length, n_poles)):
        side = rng.choice([-1.0, 1.0])
        dd = side * (float(track.width_at(s)) / 2 + gap)
        c = track.point(np.array(s), np.array(dd))
        if free(c, 0.3):
            loops.append(("pole", _square(c, 0.06, 0.0)))
    spacing = float(sur.get("prop_spacing_m", 2.5))
    for s in np.arange(rng.uniform(0, spacing), track.length, spacing):
        s = s + rng.uniform(-0.4, 0.4) * spacing
        side = rng.choice([-1.0, 1.0])
        half = float(rng.uniform(0.15, 0.5))
        dd = side * (float(track.width_at(s)) / 2 + rng.uniform(0.25, 0.9) + half)
        c = track.point(np.array(s), np.array(dd))
        if free(c, half + 0.25):
            loops.append(("prop", _square(c, half, float(track.heading_at(np.array(s)))
                                          + rng.uniform(-0.5, 0.5))))
    return loops


def _square(c: np.ndarray, h: float, ang: float) -> np.ndarray:
    """A ccw square of half-size ``h`` centred on ``c``, rotated by ``ang``."""
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return c + np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) @ R.T


def _resample_loop(p: np.ndarray, max_len: float) -> np.ndarray:
    out = []
    for i in range(len(p)):
        a, b = p[i], p[(i + 1) % len(p)]
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / max_len)))
        out.append(a + (b - a) * (np.arange(n)[:, None] / n))
    return np.vstack(out)


def build_walls(loops: list[tuple[str, np.ndarray]], rng: np.random.Generator
                ) -> tuple[Walls, np.ndarray]:
    """Segments of every loop and the wall atlas (BGR, ZMAX / WALL_RES rows) they address."""
    rows = int(round(ZMAX / WALL_RES))
    segs_a, segs_b, u0s, dus, tops, strips, props = [], [], [], [], [], [], []
    col = 0
    for what, lp in loops:
        p = lp if what != "wall" else _resample_loop(lp, 0.5)
        a, b = p, np.roll(p, -1, axis=0)
        seg_len = np.linalg.norm(b - a, axis=1)
        cum = np.concatenate(([0.0], np.cumsum(seg_len)))
        total = int(np.ceil(cum[-1] / WALL_RES)) + 1
        strip = np.empty((rows, total, 3), np.uint8)
        top = np.zeros(total)
        if what != "wall":
            kind = "pole" if what == "pole" else PROP_KINDS[int(rng.integers(0, len(PROP_KINDS)))]
            img, t = facade(kind, total, rows, WALL_RES, ZMAX, rng)
            strip[:], top[:] = img, t
        else:
            c = 0
            while c < total:
                n = min(total - c, int(rng.uniform(4.0, 12.0) / WALL_RES))
                img, t = facade(KINDS[int(rng.integers(0, len(KINDS)))], n, rows, WALL_RES, ZMAX,
                                rng)
                strip[:, c:c + n], top[c:c + n] = img, t
                c += n
        # large-scale weathering so repeated facade kinds still differ
        wn = value_noise((rows, total), 60.0, rng, 2)
        sky = np.all(strip == SKY.astype(np.uint8), axis=2)
        wn[sky] = 0.0
        strip = np.clip(strip * (1.0 + 0.10 * wn[..., None]), 0, 255).astype(np.uint8)
        strips.append(strip)
        strips.append(np.empty((rows, 8, 3), np.uint8))
        strips[-1][:] = SKY
        segs_a.append(a)
        segs_b.append(b)
        u0s.append(col + cum[:-1] / WALL_RES)
        dus.append(seg_len / WALL_RES)
        tops.append(top[np.minimum((cum[:-1] / WALL_RES).astype(int), total - 1)])
        props.append(np.full(len(a), what != "wall"))
        col += total + 8
    atlas = np.ascontiguousarray(np.hstack(strips))
    if atlas.shape[1] > 32000:  # cv2.remap addresses the source with 16-bit integer parts
        raise VOError(f"the walls need a {atlas.shape[1]}-column atlas, more than cv2.remap can "
                      "address (32000): fewer walls or props (surroundings in the track file)")
    walls = Walls(np.vstack(segs_a), np.vstack(segs_b), np.concatenate(u0s),
                  np.concatenate(dus), np.concatenate(tops), np.concatenate(props))
    return walls, atlas

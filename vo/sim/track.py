"""Track geometry: a closed centre line with lanes, loaded from a small JSON file per track.

A track file (``vo/sim/tracks/<name>.json``) gives either

* ``"kind": "oval"`` — ``straight_m``, ``inner_radius_m``, ``lanes``, ``lane_width_m``: two
  straights along x joined by two exact semicircles (the inner kerb has radius
  ``inner_radius_m``), or
* ``"kind": "spline"`` — ``points`` as ``[x, y, road_width]`` control points (metres, world ENU),
  joined by a closed centripetal Catmull-Rom spline; the road width is splined the same way and
  split into ``lanes`` equal lanes.

Both are sampled at a uniform arc-length step (``DS``). Coordinates along the track: ``s`` (arc
length of the centre line, in the file's direction of travel, which for the oval is
counter-clockwise) and ``d`` (lateral, metres, positive to the LEFT of the file's direction).
Lane 1 is the leftmost lane in the file's direction (the inside lane of the oval); lane ``k`` has
its centre at ``d = w/2 - (k - 0.5) * w / lanes``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from vo.errors import VOError

TRACK_DIR = Path(__file__).with_name("tracks")
DS = 0.02  # arc-length step of the sampled centre line (m)


def track_names() -> list[str]:
    return sorted(p.stem for p in TRACK_DIR.glob("*.json"))


@dataclass(frozen=True)
class Track:
    """A closed track sampled at uniform arc length (arrays of length N, index i at s = i*ds)."""

    name: str
    spec: dict
    xy: np.ndarray          # (N, 2) centre line
    heading: np.ndarray     # (N,) rad, unwrapped, direction of travel
    curvature: np.ndarray   # (N,) 1/m, positive = bends left
    width: np.ndarray       # (N,) road width (m)
    lanes: int
    line_width: float
    ds: float
    _tree: object = field(default=None, repr=False, compare=False)

    @property
    def length(self) -> float:
        return len(self.xy) * self.ds

    @property
    def ego_lane(self) -> int:
        return int(self.spec.get("ego_lane", 1))

    @property
    def geo_origin(self) -> tuple[float, float]:
        g = self.spec.get("geo_origin", {"lat": 52.2393, "lon": 6.8490})
        return float(g["lat"]), float(g["lon"])

    # ---- sampling along s ------------------------------------------------------------------
    def _interp(self, a: np.ndarray, s: np.ndarray) -> np.ndarray:
        f = np.mod(np.asarray(s, dtype=np.float64), self.length) / self.ds
        i0 = np.floor(f).astype(np.int64) % len(a)
        i1 = (i0 + 1) % len(a)
        w = f - np.floor(f)
        if a.ndim == 2:
            w = w[..., None]
        return a[i0] * (1 - w) + a[i1] * w

    def point(self, s: np.ndarray, d: np.ndarray | float = 0.0) -> np.ndarray:
        """World xy (…, 2) of track coordinates (s, d)."""
        s = np.asarray(s, dtype=np.float64)
        c = self._interp(self.xy, s)
        th = self.heading_at(s)
        d = np.asarray(d, dtype=np.float64)
        return c + d[..., None] * np.stack((-np.sin(th), np.cos(th)), axis=-1)

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        # interpolate the unwrapped heading, wrapping the lap's 2*pi*k jump correctly
        s = np.asarray(s, dtype=np.float64)
        f = np.mod(s, self.length) / self.ds
        i0 = np.floor(f).astype(np.int64) % len(self.heading)
        i1 = i0 + 1
        n = len(self.heading)
        h1 = np.where(i1 >= n, self.heading[0] + self._turn, self.heading[i1 % n])
        w = f - np.floor(f)
        return self.heading[i0] * (1 - w) + h1 * w

    @property
    def _turn(self) -> float:
        """Total heading change over a lap (2*pi for a simple loop, 0 for a figure eight)."""
        d = np.angle(np.exp(1j * (self.heading[0] - self.heading[-1])))
        return float(self.heading[-1] + d - self.heading[0])

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        return self._interp(self.curvature, s)

    def width_at(self, s: np.ndarray) -> np.ndarray:
        return self._interp(self.width, s)

    def lane_width_at(self, s: np.ndarray) -> np.ndarray:
        return self.width_at(s) / self.lanes

    def lane_centre_d(self, s: np.ndarray, lane: int) -> np.ndarray:
        w = self.width_at(s)
        return w / 2 - (lane - 0.5) * w / self.lanes

    def boundary_d(self, s: np.ndarray, k: int) -> np.ndarray:
        """Lateral position of lane boundary ``k`` (0 = left road edge … lanes = right edge)."""
        w = self.width_at(s)
        return w / 2 - k * w / self.lanes

    def nearest_s(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of the nearest centre-line sample for each point (M, 2); brute force in chunks."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        from scipy.spatial import cKDTree

        sub = max(1, int(round(0.2 / self.ds)))
        if self._tree is None:
            object.__setattr__(self, "_tree", cKDTree(self.xy[::sub]))
        _, coarse = self._tree.query(xy)
        coarse = coarse * sub
        best = coarse.copy()
        bd = np.full(len(xy), np.inf)
        for off in range(-sub, sub + 1):
            j = (coarse + off) % len(self.xy)
            dd = (xy[:, 0] - self.xy[j, 0]) ** 2 + (xy[:, 1] - self.xy[j, 1]) ** 2
            m = dd < bd
            bd[m], best[m] = dd[m], j[m]
        th = self.heading[best]
        rel = xy - self.xy[best]
        t = rel[:, 0] * np.cos(th) + rel[:, 1] * np.sin(th)
        d = -rel[:, 0] * np.sin(th) + rel[:, 1] * np.cos(th)
        return np.mod(best * self.ds + t, self.length), d


# ---- construction ----------------------------------------------------------------------------

def _resample_closed(pts: np.ndarray, widths: np.ndarray, ds: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Resample a dense closed polyline at uniform arc length ``ds`` (lap length rounded to ds)."""
    seg = np.linalg.norm(np.diff(np.vstack((pts, pts[:1])), axis=0), axis=1)
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    n = int(round(cum[-1] / ds))
    s = np.arange(n) * (cum[-1] / n)
    loop = np.vstack((pts, pts[:1]))
    wl = np.concatenate((widths, widths[:1]))
    x = np.interp(s, cum, loop[:, 0])
    y = np.interp(s, cum, loop[:, 1])
    return np.column_stack((x, y)), np.interp(s, cum, wl)


def _catmull_rom_closed(ctrl: np.ndarray, per_seg: int = 400, alpha: float = 0.5) -> np.ndarray:
    """Dense points of a closed centripetal Catmull-Rom spline through ``ctrl`` (M, k)."""
    m = len(ctrl)
    out = []
    t = np.linspace(0.0, 1.0, per_seg, endpoint=False)[:, None]
    for i in range(m):
        p0, p1, p2, p3 = (ctrl[(i + j) % m] for j in (-1, 0, 1, 2))

        def knot(a, b, ti):
            return ti + max(np.linalg.norm(b[:2] - a[:2]), 1e-6) ** alpha

        t0 = 0.0
        t1 = knot(p0, p1, t0)
        t2 = knot(p1, p2, t1)
        t3 = knot(p2, p3, t2)
        tt = t1 + t * (t2 - t1)
        a1 = (t1 - tt) / (t1 - t0) * p0 + (tt - t0) / (t1 - t0) * p1
        a2 = (t2 - tt) / (t2 - t1) * p1 + (tt - t1) / (t2 - t1) * p2
        a3 = (t3 - tt) / (t3 - t2) * p2 + (tt - t2) / (t3 - t2) * p3
        b1 = (t2 - tt) / (t2 - t0) * a1 + (tt - t0) / (t2 - t0) * a2
        b2 = (t3 - tt) / (t3 - t1) * a2 + (tt - t1) / (t3 - t1) * a3
        out.append((t2 - tt) / (t2 - t1) * b1 + (tt - t1) / (t2 - t1) * b2)
    return np.vstack(out)


def _oval(spec: dict, ds: float) -> tuple[np.ndarray, np.ndarray]:
    L = float(spec["straight_m"])
    n_lanes = int(spec["lanes"])
    lw = float(spec["lane_width_m"])
    w = n_lanes * lw
    r = float(spec["inner_radius_m"]) + w / 2  # centre-line radius
    if L <= 0 or r <= w / 2 or lw <= 0:
        raise VOError("oval track needs straight_m > 0, inner_radius_m > 0, lane_width_m > 0")
    lap = 2 * L + 2 * np.pi * r
    n = int(round(lap / ds))
    s = np.arange(n) * (lap / n)
    xy = np.empty((n, 2))
    # start in the middle of the bottom straight, heading +x (counter-clockwise lap)
    a = L / 2
    b = a + np.pi * r
    c = b + L
    d = c + np.pi * r
    m1 = s < a
    xy[m1] = np.column_stack((s[m1], np.full(m1.sum(), -r)))
    m2 = (s >= a) & (s < b)
    ph = (s[m2] - a) / r
    xy[m2] = np.column_stack((L / 2 + r * np.sin(ph), -r * np.cos(ph)))
    m3 = (s >= b) & (s < c)
    xy[m3] = np.column_stack((L / 2 - (s[m3] - b), np.full(m3.sum(), r)))
    m4 = (s >= c) & (s < d)
    ph = (s[m4] - c) / r
    xy[m4] = np.column_stack((-L / 2 - r * np.sin(ph), r * np.cos(ph)))
    m5 = s >= d
    xy[m5] = np.column_stack((-L / 2 + (s[m5] - d), np.full(m5.sum(), -r)))
    return xy, np.full(n, w)


def build_track(name: str, spec: dict, ds: float = DS) -> Track:
    kind = spec.get("kind")
    if kind == "oval":
        xy, width = _oval(spec, ds)
        heading = None
    elif kind == "spline":
        ctrl = np.asarray(spec["points"], dtype=np.float64)
        if ctrl.ndim != 2 or ctrl.shape[1] != 3 or len(ctrl) < 4:
            raise VOError(f"track {name!r}: 'points' must be at least 4 [x, y, width] rows")
        dense = _catmull_rom_closed(ctrl)
        xy, width = _resample_closed(dense[:, :2], dense[:, 2], ds)
        heading = None
    else:
        raise VOError(f"track {name!r}: unknown kind {kind!r} (expected oval or spline)")
    n = len(xy)
    lap_ds = float(np.linalg.norm(np.diff(np.vstack((xy, xy[:1])), axis=0), axis=1).sum()) / n
    if heading is None:
        nxt = np.roll(xy, -1, axis=0)
        prv = np.roll(xy, 1, axis=0)
        tang = nxt - prv
        heading = np.unwrap(np.arctan2(tang[:, 1], tang[:, 0]))
    dh = np.diff(np.concatenate((heading, [heading[0] + _lap_turn(heading)])))
    curv = np.convolve(np.concatenate((dh[-25:], dh, dh[:25])), np.ones(51) / 51, "same")[25:-25]
    curv = curv / lap_ds
    curv = 0.5 * (curv + np.roll(curv, 1))
    lanes = int(spec.get("lanes", 1))
    if lanes < 1:
        raise VOError(f"track {name!r}: lanes must be >= 1")
    return Track(name=name, spec=spec, xy=xy, heading=heading, curvature=curv, width=width,
                 lanes=lanes, line_width=float(spec.get("line_width_m", 0.05)), ds=lap_ds)


def _lap_turn(heading: np.ndarray) -> float:
    d = np.angle(np.exp(1j * (heading[0] - heading[-1])))
    return float(heading[-1] + d - heading[0])


@lru_cache(maxsize=8)
def load_track(name: str) -> Track:
    """The named track from ``vo/sim/tracks/<name>.json`` (a path to a JSON file also works)."""
    p = Path(name)
    if p.suffix == ".json" and p.is_file():
        path = p
    else:
        path = TRACK_DIR / f"{name}.json"
        if not path.is_file():
            raise VOError(f"unknown track {name!r}; known: {', '.join(track_names())}")
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise VOError(f"cannot read track file: {e}", path) from None
    if not isinstance(spec, dict):
        raise VOError("track file must hold a JSON object", path)
    return build_track(str(spec.get("name", path.stem)), spec)

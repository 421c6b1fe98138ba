"""Geotag CSV reader. The header names the columns: ``frame`` or ``index`` (into the source) or
``timestamp``; then ``x,y,z`` (local metres) or ``lat,lon[,alt]`` (WGS84 degrees, turned into
local east/north/up metres about the first row); optional orientation ``qx,qy,qz,qw`` (the
tagged camera's rotation, camera-to-world) or ``yaw_deg`` (heading of a vehicle's forward axis,
counter-clockwise from east). ``groundtruth/geotags.csv`` of a kart recording is read as is.

Garbled rows (unparseable or non-finite numbers, wrong field count, repeated keys) are skipped
and named in ``GeoTags.skipped``; a file with more garbled rows than good ones is refused.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retrieval import RetrievalError

EARTH_R = 6378137.0   # WGS84 equatorial radius (m), as vo.sim.record.geo_of


@dataclass(frozen=True)
class GeoTags:
    """``key`` per row: source frame index (``key_kind == "frame"``) or timestamp (s);
    ``xyz`` local metres; ``yaw`` (rad) or ``quat`` (x, y, z, w) where the file gives them."""

    key_kind: str
    key: np.ndarray
    xyz: np.ndarray
    yaw: np.ndarray | None
    quat: np.ndarray | None
    geo_origin: tuple[float, float] | None   # (lat, lon) of local (0, 0) when read from lat/lon
    skipped: tuple[tuple[int, str], ...]     # (line number, reason)
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.key)


def _floats(row: list[str], cols: list[int]) -> list[float]:
    out = []
    for c in cols:
        v = float(row[c])
        if not math.isfinite(v):
            raise ValueError(f"non-finite value {row[c]!r}")
        out.append(v)
    return out


def parse_geotags(text: str, path: Path | None = None) -> GeoTags:
    lines = [ln for ln in text.splitlines()]
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    if not rows or not any(c.strip() for c in rows[0]):
        raise RetrievalError("geotag file is empty (expected a header such as "
                             "index,x,y,z or timestamp,lat,lon)", path)
    head = [c.strip().lower() for c in rows[0]]
    col = {name: i for i, name in enumerate(head)}
    if "frame" in col:
        key_kind, kcol = "frame", col["frame"]
    elif "index" in col:
        key_kind, kcol = "frame", col["index"]
    elif "timestamp" in col:
        key_kind, kcol = "timestamp", col["timestamp"]
    else:
        raise RetrievalError(f"geotag header {','.join(head)!r} has no frame, index or "
                             "timestamp column", path)
    if all(c in col for c in ("x", "y", "z")):
        pos_kind, pcols = "xyz", [col["x"], col["y"], col["z"]]
    elif "lat" in col and "lon" in col:
        pos_kind = "latlon"
        pcols = [col["lat"], col["lon"]] + ([col["alt"]] if "alt" in col else [])
    else:
        raise RetrievalError(f"geotag header {','.join(head)!r} has neither x,y,z nor lat,lon",
                             path)
    qcols = [col[c] for c in ("qx", "qy", "qz", "qw")] if all(
        c in col for c in ("qx", "qy", "qz", "qw")) else None
    ycol = col.get("yaw_deg") if qcols is None else None
    keys, pos, quats, yaws, skipped, seen = [], [], [], [], [], set()
    for ln, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            if len(row) != len(head):
                raise ValueError(f"{len(row)} fields, the header has {len(head)}")
            k = float(row[kcol])
            if key_kind == "frame":
                if not k.is_integer() or k < 0:
                    raise ValueError(f"frame index {row[kcol]!r} is not a whole number >= 0")
                k = int(k)
            elif not math.isfinite(k):
                raise ValueError(f"timestamp {row[kcol]!r} is not finite")
            if k in seen:
                raise ValueError(f"{key_kind} {row[kcol]} repeated")
            p = _floats(row, pcols)
            if pos_kind == "latlon" and not (-90 <= p[0] <= 90 and -180 <= p[1] <= 180):
                raise ValueError(f"lat/lon {p[0]}, {p[1]} out of range")
            q = _floats(row, qcols) if qcols else None
            if q is not None and not 0.5 < np.linalg.norm(q) < 2.0:
                raise ValueError("quaternion far from unit length")
            y = _floats(row, [ycol])[0] if ycol is not None else None
        except (ValueError, IndexError) as e:
            skipped.append((ln, str(e)))
            continue
        seen.add(k)
        keys.append(k)
        pos.append(p + [0.0] * (3 - len(p)))
        if q is not None:
            quats.append(np.asarray(q) / np.linalg.norm(q))
        if y is not None:
            yaws.append(math.radians(y))
    if not keys:
        raise RetrievalError("geotag file has no usable rows" + (
            f" (first problem, line {skipped[0][0]}: {skipped[0][1]})" if skipped else ""), path)
    if len(skipped) > len(keys):
        raise RetrievalError(f"geotag file is mostly garbled: {len(skipped)} bad rows, "
                             f"{len(keys)} good (first: line {skipped[0][0]}: "
                             f"{skipped[0][1]})", path)
    P = np.asarray(pos, dtype=np.float64)
    origin = None
    if pos_kind == "latlon":
        lat0, lon0 = float(P[0, 0]), float(P[0, 1])
        origin = (lat0, lon0)
        east = np.radians(P[:, 1] - lon0) * EARTH_R * math.cos(math.radians(lat0))
        north = np.radians(P[:, 0] - lat0) * EARTH_R
        P = np.column_stack((east, north, P[:, 2]))
    key = np.asarray(keys, dtype=np.int64 if key_kind == "frame" else np.float64)
    return GeoTags(key_kind, key, P, np.asarray(yaws) if yaws else None,
                   np.asarray(quats) if quats else None, origin, tuple(skipped), path)


def read_geotags(path: str | Path) -> GeoTags:
    from vo.fileio import read_user_text

    p = Path(path)
    return parse_geotags(read_user_text(p, "geotag file", RetrievalError), p)


def match_frames(tags: GeoTags, frame_index: np.ndarray, timestamps: np.ndarray,
                 max_dt: float = 0.02) -> np.ndarray:
    """Row of ``tags`` for each source frame (-1 where the file has none): by index, or by the
    nearest timestamp within ``max_dt`` seconds."""
    frame_index = np.asarray(frame_index)
    out = np.full(len(frame_index), -1, dtype=np.int64)
    if tags.key_kind == "frame":
        pos = {int(k): i for i, k in enumerate(tags.key)}
        for j, f in enumerate(frame_index):
            out[j] = pos.get(int(f), -1)
        return out
    order = np.argsort(tags.key)
    ks = tags.key[order]
    ts = np.asarray(timestamps, dtype=np.float64)
    i = np.clip(np.searchsorted(ks, ts), 1, max(len(ks) - 1, 1))
    lo, hi = ks[i - 1], ks[np.minimum(i, len(ks) - 1)]
    near = np.where(np.abs(ts - lo) <= np.abs(ts - hi), i - 1, np.minimum(i, len(ks) - 1))
    ok = np.abs(ks[near] - ts) <= max_dt
    out[ok] = order[near[ok]]
    return out

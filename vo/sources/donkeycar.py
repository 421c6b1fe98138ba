"""Donkeycar "tub v2" recordings (``../shared/data/donkeycar_tub_outdoor_sigsfig``).

```
TUB/
  manifest.json           JSON lines: inputs, types, metadata, sessions, and the catalog
                          manifest {"paths": [...catalogs], "deleted_indexes": [...]}
  catalog_0.catalog ...   JSON lines: _index, _timestamp_ms, cam/image_array, user/angle,
                          user/throttle, user/mode (pilot/angle, pilot/throttle when driven
                          by the autopilot)
  images/<index>_cam_image_array_.jpg
```
Frames are the catalog records in ``_index`` order, without ``deleted_indexes``; ``Frame.index``
is the position (0..N-1), ``record_indices`` the tub's ``_index``. ``controls`` holds
``timestamp`` (s), ``steer`` (``user/angle``, positive = right as in donkeycar),
``throttle`` (``user/throttle``), ``brake`` (0: donkeycar has none), one per frame; with
``pilot=True`` the ``pilot/*`` values are used where the record has them.

No calibration exists for these cars. Without ``camera=`` a nominal camera is assumed, with
a warning: the wide-angle lens most donkeycar kits ship (160 degrees diagonal field of view),
modelled as a distortion-free pinhole whose focal length matches that lens at the image
centre: f = half-diagonal / half-FOV in radians (71.6 px at 160x120, i.e. about 96 degrees
horizontal as a pinhole). Good enough for lane geometry in image space, not for metric VO.
Images are colour BGR as stored (``grey=True`` converts).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.fileio import read_error
from vo.sources.imageio import (
    ImageSequence,
    find_calibration,
    first_image_size,
    pick_camera,
    reject_unknown_options,
)

log = logging.getLogger("vo.sources.donkeycar")

NOMINAL_DIAGONAL_FOV_DEG = 160.0


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "manifest.json").is_file() and any(
        path.glob("catalog_*.catalog"))


def nominal_donkey_camera(width: int, height: int,
                          diagonal_fov_deg: float = NOMINAL_DIAGONAL_FOV_DEG) -> PinholeCamera:
    """The assumed camera (see the module doc)."""
    half_diag = 0.5 * float(np.hypot(width, height))
    f = half_diag / np.radians(diagonal_fov_deg / 2.0)
    return PinholeCamera(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def _json_lines(path: Path) -> list[tuple[int, object]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise VOError(f"cannot read: {read_error(e)}", path) from None
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append((lineno, json.loads(line)))
        except (json.JSONDecodeError, RecursionError):
            out.append((lineno, None))
    return out


def read_manifest(path: Path) -> tuple[list[str], set[int]]:
    """(catalog file names, deleted indexes) from ``manifest.json``."""
    paths: list[str] = []
    deleted: set[int] = set()
    for lineno, obj in _json_lines(path / "manifest.json"):
        if obj is None:
            raise VOError(f"line {lineno}: not valid JSON", path / "manifest.json")
        if isinstance(obj, dict) and "paths" in obj:
            if not isinstance(obj["paths"], list):
                raise VOError("'paths' must be a list of catalog names", path / "manifest.json")
            paths = [str(p) for p in obj["paths"]]
            try:
                deleted = {int(i) for i in obj.get("deleted_indexes", [])}
            except (TypeError, ValueError):
                raise VOError("deleted_indexes must be whole numbers",
                              path / "manifest.json") from None
    if not paths:
        paths = sorted((p.name for p in path.glob("catalog_*.catalog")),
                       key=lambda n: int(re.sub(r"\D", "", n) or 0))
    return paths, deleted


def _num(rec: dict, key: str, default: float | None, cat: Path, lineno: int) -> float:
    v = rec.get(key, default)
    if v is None or isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise VOError(f"line {lineno}: {key!r} missing or not a number", cat)
    return float(v)


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         pilot: bool = False, max_frames: int | None = None, stride: int = 1,
         indices: Sequence[int] | None = None, grey: bool | None = None,
         **kw) -> ImageSequence:
    """Open a donkeycar tub v2 folder (see the module doc)."""
    reject_unknown_options(kw, "donkeycar")
    path = Path(path)
    if not (path / "manifest.json").is_file():
        raise VOError("not a donkeycar tub (no manifest.json)", path)
    catalogs, deleted = read_manifest(path)
    records: dict[int, dict] = {}
    bad_lines = 0
    for name in catalogs:
        cat = path / name
        if not cat.is_file():
            raise VOError("catalog listed in manifest.json is missing", cat)
        for lineno, rec in _json_lines(cat):
            if not isinstance(rec, dict):
                bad_lines += 1
                log.warning("%s: line %d is not a JSON record; skipped", cat, lineno)
                continue
            idx = rec.get("_index")
            if isinstance(idx, bool) or not isinstance(idx, int):
                raise VOError(f"line {lineno}: record without an integer _index", cat)
            if idx in deleted:
                continue
            img = rec.get("cam/image_array")
            if not isinstance(img, str) or not img:
                raise VOError(f"line {lineno}: record without cam/image_array", cat)
            _num(rec, "_timestamp_ms", None, cat, lineno)
            records[idx] = rec
    if not records:
        raise VOError("the tub has no records", path)
    order = sorted(records)
    recs = [records[i] for i in order]
    files = [path / "images" / r["cam/image_array"] for r in recs]
    t = np.array([float(r["_timestamp_ms"]) / 1000.0 for r in recs])

    def value(r: dict, key: str) -> float:
        pk = key.replace("user/", "pilot/")
        if pilot and isinstance(r.get(pk), int | float) and not isinstance(r.get(pk), bool):
            return float(r[pk])
        v = r.get(key, 0.0)
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else 0.0

    controls = {
        "timestamp": t,
        "steer": np.clip(np.array([value(r, "user/angle") for r in recs]), -1.0, 1.0),
        "throttle": np.array([value(r, "user/throttle") for r in recs]),
        "brake": np.zeros(len(recs)),
        "record_index": np.array(order, dtype=np.int64),
    }
    if camera is None and find_calibration(path) is None:
        w, h = first_image_size(files)
        cam = nominal_donkey_camera(w, h)
        log.warning("%s: no calibration for this car; assuming a nominal %g deg (diagonal) "
                    "wide-angle camera, fx=fy=%.1f px (pass --calib / camera= for a real one)",
                    path, NOMINAL_DIAGONAL_FOV_DEG, cam.fx)
    else:
        cam = pick_camera(camera, files, path)
    src = ImageSequence(path, cam, files, t, None, None, None, controls, kind="donkeycar",
                        max_frames=max_frames, stride=stride, indices=indices, grey=grey)
    src.bad_catalog_lines = bad_lines  # type: ignore[attr-defined]
    return src

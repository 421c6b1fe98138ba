"""Kart recordings (the layout ``kartvo sim render`` writes; see notes/CONTRACTS.md).

Reads one camera (``cam``, default ``centre``) of a recording: images from
``<cam>/images/NNNNNN.png``, the calibration from ``<cam>/intrinsics.json``, timestamps and
commands from ``controls.csv`` and, when present, the ground truth from ``groundtruth/``
(camera poses, lane labels, lateral offsets, geo-tags, revisits). A real kart recording that has
only images, ``controls.csv`` and intrinsics reads the same way with ``groundtruth = None``.
"""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sources.base import Frame
from vo.sources.imageio import SkipLog, decode_image
from vo.trajectory import Trajectory

log = logging.getLogger(__name__)

IMAGE_EXTS = (".png", ".jpg", ".jpeg")


def _camera_dirs(p: Path) -> list[str]:
    return sorted(d.name for d in p.iterdir() if d.is_dir() and (d / "images").is_dir())


def detect(path: str | Path) -> bool:
    p = Path(path)
    if not p.is_dir():
        return False
    mf = p / "recording.json"
    if mf.is_file():
        try:
            meta = json.loads(mf.read_text(encoding="utf-8"))
        except (OSError, ValueError):  # garbled: still a recording, open() says what is wrong
            return True
        if not isinstance(meta, dict):
            return True
        return str(meta.get("format", "")).startswith("kartvo-recording")
    return (p / "controls.csv").is_file() and bool(_camera_dirs(p))


def read_csv_columns(path: Path) -> dict[str, np.ndarray]:
    """A numeric CSV with a header as a dict of float arrays (empty arrays if no rows)."""
    try:
        with Path(path).open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except UnicodeDecodeError:
        raise VOError("not a CSV text file (not UTF-8)", path) from None
    except csv.Error as e:
        raise VOError(f"not a CSV file ({e})", path) from None
    except OSError as e:
        raise VOError(f"cannot read: {e.strerror or e}", path) from None
    if not rows:
        raise VOError("empty CSV file (expected a header line)", path)
    head = [h.strip() for h in rows[0]]
    vals: list[list[float]] = []
    for lineno, r in enumerate(rows[1:], start=2):
        if not r or not any(c.strip() for c in r):
            continue
        if len(r) != len(head):
            raise VOError(f"line {lineno}: {len(r)} values for the {len(head)} columns of the "
                          "header", path)
        try:
            v = [float(c) for c in r]
        except ValueError:
            raise VOError(f"line {lineno}: not a number", path) from None
        vals.append(v)
    out: dict[str, np.ndarray] = {}
    arr = np.array(vals, dtype=np.float64).reshape(-1, len(head))
    for k, h in enumerate(head):
        out[h] = arr[:, k]
    return out


def _load_camera(p: Path) -> PinholeCamera:
    """A camera's intrinsics.json (checked like any calibration file: the error names it)."""
    from vo.camera import camera_from_json_text

    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise VOError("missing intrinsics.json for this camera (or pass a camera)", p) from None
    except (OSError, UnicodeDecodeError) as e:
        from vo.fileio import read_error

        raise VOError(f"cannot read: {read_error(e)}", p) from None
    return camera_from_json_text(text, p)


class KartLog:
    """One camera of a kart recording as a frame source."""

    def __init__(self, path: Path, cam: str = "centre", camera: PinholeCamera | None = None,
                 indices: Sequence[int] | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise VOError("no such recording folder", self.path)
        self.meta: dict = {}
        mf = self.path / "recording.json"
        if mf.is_file():
            try:
                self.meta = json.loads(mf.read_text(encoding="utf-8"))
            except UnicodeDecodeError:
                raise VOError("not a recording manifest (not UTF-8 JSON text)", mf) from None
            except json.JSONDecodeError as e:
                raise VOError(f"not valid JSON (line {e.lineno}: {e.msg})", mf) from None
            except OSError as e:
                raise VOError(f"cannot read: {e.strerror or e}", mf) from None
            if not isinstance(self.meta, dict):
                raise VOError("expected a JSON object with the recording's format, cameras "
                              "and fps", mf)
        cams = _camera_dirs(self.path)
        if cam not in cams:
            raise VOError(f"no camera {cam!r} in this recording (has: {', '.join(cams) or 'none'})",
                          self.path)
        self.cam = cam
        self.complete = (self.path / "COMPLETE").exists()
        if self.meta.get("synthetic") and not self.complete:
            log.warning("%s: no COMPLETE marker: an interrupted render (re-run it to finish)",
                        self.path)
        img_dir = self.path / cam / "images"
        files = sorted(f for f in img_dir.iterdir() if f.suffix.lower() in IMAGE_EXTS
                       and not f.name.startswith("."))
        self._files: list[tuple[int, Path]] = []
        for f in files:
            try:
                self._files.append((int(f.stem), f))
            except ValueError:
                log.warning("skipping %s: file name is not a frame number", f)
        if indices is not None:                     # positions 0..n-1 to keep, in this order
            sel = [int(k) for k in indices]
            bad = [k for k in sel if not 0 <= k < len(self._files)]
            if bad:
                raise VOError(f"frame position {bad[0]} out of range (0-{len(self._files) - 1})",
                              self.path)
            self._files = [self._files[k] for k in sel]
        self.camera = camera or _load_camera(self.path / cam / "intrinsics.json")
        self.controls: dict[str, np.ndarray] | None = None
        self._ctrl_all: dict[str, np.ndarray] | None = None
        cf = self.path / "controls.csv"
        idx = np.array([i for i, _ in self._files], dtype=np.int64)
        self.frame_indices = idx
        if cf.is_file():
            c = read_csv_columns(cf)
            need = ("index", "timestamp", "steer", "throttle", "brake")
            missing = [k for k in need if k not in c]
            if missing:
                raise VOError(f"controls.csv lacks column(s) {', '.join(missing)}", cf)
            self._ctrl_all = c
            pos = {int(v): k for k, v in enumerate(c["index"])}
            keep = [k for k, i in enumerate(idx) if int(i) in pos]
            if len(keep) < len(idx):
                log.warning("%s: %d images have no controls.csv row; skipped",
                            self.path, len(idx) - len(keep))
                self._files = [self._files[k] for k in keep]
                idx = idx[keep]
                self.frame_indices = idx
            rows = np.array([pos[int(i)] for i in idx], dtype=np.int64)
            self.controls = {k: c[k][rows] for k in ("timestamp", "steer", "throttle", "brake")}
            self.timestamps = self.controls["timestamp"]
        else:
            fps = float(self.meta.get("fps", 30.0))
            self.timestamps = idx / fps
        self._gt: Trajectory | None = None
        self._gt_loaded = False

    # ---- ground truth --------------------------------------------------------------------
    @property
    def groundtruth(self) -> Trajectory | None:
        if not self._gt_loaded:
            self._gt_loaded = True
            f = self.path / "groundtruth" / f"{self.cam}_tum.txt"
            if f.is_file():
                full = Trajectory.from_tum(f)
                if len(full) <= int(self.frame_indices.max(initial=-1)):
                    raise VOError(f"{len(full)} ground-truth poses for frame indices up to "
                                  f"{int(self.frame_indices.max())}", f)
                self._gt = full.subset(self.frame_indices)
        return self._gt

    def _gt_csv(self, name: str) -> dict[str, np.ndarray] | None:
        f = self.path / "groundtruth" / name
        return read_csv_columns(f) if f.is_file() else None

    @property
    def lateral(self) -> dict[str, np.ndarray] | None:
        """groundtruth/lateral.csv columns, one row per frame in iteration order."""
        c = self._gt_csv("lateral.csv")
        if c is None:
            return None
        pos = {int(v): k for k, v in enumerate(c["index"])}
        rows = np.array([pos[int(i)] for i in self.frame_indices], dtype=np.int64)
        return {k: v[rows] for k, v in c.items()}

    @property
    def geotags(self) -> dict[str, np.ndarray] | None:
        return self._gt_csv("geotags.csv")

    @property
    def revisits(self) -> dict[str, np.ndarray] | None:
        return self._gt_csv("revisits.csv")

    @property
    def lanes(self) -> list[dict] | None:
        """Lane labels (``kartvo-lane-labels/1`` entries) of this camera, in iteration order."""
        f = self.path / "groundtruth" / f"lanes_{self.cam}.json"
        if not f.is_file():
            return None
        try:
            d = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise VOError(f"bad lane labels ({e.__class__.__name__})", f) from None
        by_file = {e["file"]: e for e in d.get("images", [])}
        out = []
        for _, p in self._files:
            rel = f"{self.cam}/images/{p.name}"
            out.append(by_file.get(rel, {"file": rel, "left": None, "right": None}))
        return out

    @property
    def lanes_path(self) -> Path:
        return self.path / "groundtruth" / f"lanes_{self.cam}.json"

    # ---- frames --------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._files)

    def image_path(self, k: int) -> Path:
        return self._files[k][1]

    def __iter__(self) -> Iterator[Frame]:
        gt = self.groundtruth
        skips = SkipLog(log)
        for k, (i, f) in enumerate(self._files):
            img, why = decode_image(f, grey=False)
            if img is None:
                skips.skip(f, why, int(i))
                continue
            yield Frame(index=int(i), timestamp=float(self.timestamps[k]), image=img,
                        camera=self.camera, gt_pose=None if gt is None else gt.poses[k])
        skips.summary(len(self._files), self.path / self.cam / "images")


def open(path: str | Path, camera: PinholeCamera | None = None, cam: str = "centre",
         indices: Sequence[int] | None = None, **kw) -> KartLog:  # noqa: A001 - reader protocol
    if kw:
        log.debug("kartlog: ignoring options %s", ", ".join(kw))
    return KartLog(Path(path), cam=cam, camera=camera, indices=indices)

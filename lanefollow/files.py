"""Reading images for the lane commands (any frame source, a labels file, one image, a video)
and writing detections / overlays. The edges of the package: everything else is pure."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lanefollow import LaneError
from lanefollow.boundaries import LaneBoundaries
from lanefollow.evaluate import LABELS_FORMAT, load_labels
from vo.errors import KartvoError
from vo.fileio import atomic_imwrite, atomic_write_json, read_user_text

log = logging.getLogger(__name__)

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm"}
VIDEO_EXT = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm"}
NOMINAL_HFOV_DEG = 74.3   # LaneConfig.hfov_deg's default: the kart camera of the seed study
DEFAULT_VIDEO_FPS = 10.0  # overlay videos of sources without a frame rate (images, labels)


@dataclass(frozen=True)
class Item:
    key: str                       # the "file" of the detections entry
    image: np.ndarray | None       # None when unreadable (then: no boundary)
    index: int


def is_recording(path: Path) -> bool:
    return path.is_dir() and (path / "recording.json").is_file()


def open_frames(path: Path, cam: str = "centre", calib: str | Path | None = None,
                source_type: str | None = None, hfov_deg: float = NOMINAL_HFOV_DEG) -> Any:
    """A vo.sources frame source; kart recordings open camera ``cam``. ``calib`` overrides the
    source's calibration; a plain image folder without one gets a nominal camera of
    ``hfov_deg`` (with a warning), as a donkeycar tub does."""
    from vo.sources import detect_source_type, open_source
    from vo.sources.imageio import find_calibration

    kind = source_type or detect_source_type(path)
    camera: Any = calib
    if kind == "images" and calib is None and find_calibration(path, path.parent) is None:
        camera = f"nominal:{hfov_deg:g}"
        log.warning("%s: no calibration for these images; assuming a nominal %g deg (horizontal) "
                    "camera (pass --calib FILE for a real one)", path, hfov_deg)
    if kind == "kartlog":
        return open_source(path, kind, camera=camera, cam=cam)
    if cam != "centre":
        raise LaneError(f"--cam selects a camera of a kart recording; this is a {kind} source",
                        path)
    return open_source(path, kind, camera=camera)


def _labels_base(p: Path) -> Path:
    base = p.parent
    # a recording's groundtruth/lanes_<cam>.json names files relative to the recording root
    if base.name == "groundtruth" and (base.parent / "recording.json").exists():
        base = base.parent
    return base


def _check_segment(v: Any, side: str, k: int, p: Path) -> None:
    if v is None:
        return
    ok = isinstance(v, list) and len(v) == 4 and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    if not ok:
        raise LaneError(f"entry {k}: {side!r} must be null or [x1, y1, x2, y2] (4 finite "
                        f"numbers), got {json.dumps(v)[:60]}", p)


def read_labels(path: str | Path, check_files: bool = False) -> tuple[list[dict[str, Any]], Path]:
    """:func:`lanefollow.evaluate.load_labels` after checking the file's shape: every entry an
    object with a ``file`` name, every boundary null or 4 finite numbers, negatives names or
    objects with a ``file``; with ``check_files`` every image it names must exist. Anything
    else raises :class:`LaneError` naming the file, the entry and the problem."""
    p = Path(path)
    text = read_user_text(p, "lane labels file", LaneError,
                          expected=f"; expected {LABELS_FORMAT} JSON")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LaneError(f"not valid JSON (line {e.lineno}: {e.msg})", p) from None
    except RecursionError:
        raise LaneError("not valid JSON (too deeply nested)", p) from None
    if not isinstance(data, dict) or data.get("format") != LABELS_FORMAT:
        raise LaneError(f"not a {LABELS_FORMAT} file (its 'format' must say so)", p)
    images, negatives = data.get("images", []), data.get("negatives", [])
    for key, v in (("images", images), ("negatives", negatives)):
        if not isinstance(v, list):
            raise LaneError(f"{key!r} must be a list of entries", p)
    for k, e in enumerate(images):
        if not isinstance(e, dict):
            raise LaneError(f"image entry {k} must be an object with 'file', 'left', 'right'", p)
        if not isinstance(e.get("file"), str) or not e["file"]:
            raise LaneError(f"image entry {k} has no 'file' name", p)
        for side in ("left", "right"):
            _check_segment(e.get(side), side, k, p)
    for k, n in enumerate(negatives):
        if not (isinstance(n, str) and n) and not (isinstance(n, dict) and isinstance(
                n.get("file"), str) and n["file"]):
            raise LaneError(f"negative entry {k} must be a file name or an object with 'file'",
                            p)
    entries, base = load_labels(p)
    if check_files:
        missing = [e["file"] for e in entries if not (base / e["file"]).is_file()]
        if missing:
            raise LaneError(f"{len(missing)} image(s) named here do not exist (first: "
                            f"{missing[0]}, relative to {base})", p)
    return entries, base


def _lane_image(path: Path) -> tuple[np.ndarray | None, str]:
    """A BGR 8-bit image for the detector (16-bit and grey files converted), or (None, why)."""
    from vo.sources.imageio import decode_image

    img, why = decode_image(path)
    return (None, why) if img is None else (_to_bgr8(img), "")


def video_fps(path: Path) -> float | None:
    cap = cv2.VideoCapture(str(path))
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
    finally:
        cap.release()
    return fps if math.isfinite(fps) and 0 < fps < 1000 else None


def source_fps(source: str | Path, src: Any = None) -> float | None:
    """The frame rate of a SOURCE (a video's own, a recording's or a frame source's median
    timestamp step), or None when it has none (one image, a labels file)."""
    p = Path(source)
    if p.is_file() and p.suffix.lower() in VIDEO_EXT:
        return video_fps(p)
    meta_fps = getattr(src, "meta", {}).get("fps") if isinstance(getattr(src, "meta", None),
                                                                  dict) else None
    if isinstance(meta_fps, int | float) and not isinstance(meta_fps, bool) and 0 < meta_fps:
        return float(meta_fps)
    t = getattr(src, "timestamps", None)
    if getattr(src, "kind", None) == "images":  # a plain folder's times are frame numbers
        return None
    if t is not None and len(t) > 1:
        dt = float(np.median(np.diff(np.asarray(t, dtype=np.float64))))
        if math.isfinite(dt) and 1e-3 < dt < 10:
            return 1.0 / dt
    return None


def iter_items(source: str | Path, cam: str = "centre", max_frames: int | None = None,
               calib: str | Path | None = None, source_type: str | None = None,
               hfov_deg: float = NOMINAL_HFOV_DEG,
               ) -> tuple[Iterator[Item], int | None, Any]:
    """(items, count or None, the frame source or None) for any supported SOURCE.

    A labels file's images must all exist; an image that cannot be decoded (in a labels file,
    or given alone) raises :class:`LaneError` naming it and why."""
    p = Path(source)
    if not p.exists():
        raise LaneError("no such file or folder", p)
    if max_frames is not None and max_frames < 1:
        raise LaneError(f"--max-frames must be at least 1, got {max_frames}")
    if source_type is None and p.is_file() and p.suffix.lower() == ".json":
        entries, base = read_labels(p, check_files=True)
        entries = entries[:max_frames] if max_frames else entries

        def from_labels() -> Iterator[Item]:
            for i, e in enumerate(entries):
                img, why = _lane_image(base / e["file"])
                if img is None:
                    raise LaneError(f"{why} (named in {p.name})", base / e["file"])
                yield Item(e["file"], img, i)

        return from_labels(), len(entries), None
    if source_type is None and p.is_file() and p.suffix.lower() in IMAGE_EXT:
        img, why = _lane_image(p)
        if img is None:
            raise LaneError(why, p)
        return iter([Item(p.name, img, 0)]), 1, None
    if source_type is None and p.is_file() and p.suffix.lower() in VIDEO_EXT:
        if p.stat().st_size == 0:
            raise LaneError("empty file (0 bytes), not a video", p)
        cap = cv2.VideoCapture(str(p))
        ok, first = cap.read() if cap.isOpened() else (False, None)
        if not ok:
            cap.release()
            raise LaneError("cannot open video (not a video, or a codec OpenCV lacks)", p)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None

        def from_video() -> Iterator[Item]:
            i, img = 0, first
            try:
                while max_frames is None or i < max_frames:
                    if i > 0:
                        ok, img = cap.read()
                        if not ok:
                            break
                    yield Item(f"{p.name}#{i:06d}", img, i)
                    i += 1
            finally:
                cap.release()

        return from_video(), (min(n, max_frames) if n and max_frames else n), None
    from vo.sources import detect_source_type

    try:
        kind = source_type or detect_source_type(p)
    except KartvoError as e:
        if p.is_dir():
            raise LaneError("not a frame source, labels file, image or video: no images in it "
                            "and no known layout (see datasets/README.md; force one with "
                            "--source-type)", p) from None
        raise LaneError(f"not a frame source, labels file, image or video ({e.message})",
                        p) from None
    src = open_frames(p, cam, calib, kind, hfov_deg)
    names: dict[int, str] = {}
    files = getattr(src, "files", None)
    ids = getattr(src, "frame_indices", None)
    if files is None and ids is not None and hasattr(src, "image_path"):
        files = [src.image_path(k) for k in range(len(ids))]
    if files is not None and ids is not None:
        for i, f in zip(ids, files, strict=False):
            try:
                names[int(i)] = Path(f).relative_to(src.path).as_posix()
            except ValueError:
                names[int(i)] = Path(f).name

    def from_source() -> Iterator[Item]:
        for k, fr in enumerate(src):
            if max_frames is not None and k >= max_frames:
                break
            img = fr.image
            if img.dtype != np.uint8 or img.ndim == 2:
                img = _to_bgr8(img)
            yield Item(names.get(fr.index, f"frame_{fr.index:06d}"), img, fr.index)

    n = len(src)
    return from_source(), (min(n, max_frames) if max_frames else n), src


def _to_bgr8(img: np.ndarray) -> np.ndarray:
    """8-bit BGR (16-bit scaled as cv2.imread(IMREAD_COLOR) would give it; grey to BGR)."""
    if img.dtype != np.uint8:
        scale = 255.0 / np.iinfo(img.dtype).max if img.dtype.kind in "ui" else 255.0
        img = (img.astype(np.float64) * scale).clip(0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img


def annotation_name(key: str) -> str:
    """The overlay file name of a detections key: folders joined with '_', no '..' parts and
    no leading dot (a negative named '../tum/images/000000.png' is not a hidden file)."""
    parts = [q for q in Path(key.replace("#", "_")).parts if q not in ("..", ".", "/")]
    name = "_".join(parts).lstrip("._") or "frame"
    if Path(name).suffix.lower() in IMAGE_EXT:  # only an image extension: a video's frames
        name = name[: -len(Path(name).suffix)]   # (clip.mp4_000003) keep one file each
    return f"{name}.png"


def detections_json(entries: list[dict[str, Any]], preset: str) -> dict[str, Any]:
    return {"format": LABELS_FORMAT, "image_size_note": "pixels of original image, x right, "
            "y down", "detector": f"kartvo lane detect (preset {preset})", "images": entries}


def entry(key: str, image: np.ndarray | None, b: LaneBoundaries) -> dict[str, Any]:
    h, w = (image.shape[:2] if isinstance(image, np.ndarray) and image.ndim >= 2 else (0, 0))
    return {"file": key, "width": int(w), "height": int(h), **b.to_json(),
            "confidence": round(b.confidence, 3), "reason": b.reason}


def draw(image: np.ndarray, b: LaneBoundaries, text: str = "") -> np.ndarray:
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    t = max(1, round(out.shape[1] / 400))
    for seg, colour in ((b.left, (0, 0, 255)), (b.right, (255, 0, 255))):
        if seg is not None:
            p1 = (int(round(seg[0] * 16)), int(round(seg[1] * 16)))
            p2 = (int(round(seg[2] * 16)), int(round(seg[3] * 16)))
            cv2.line(out, p1, p2, colour, t, cv2.LINE_AA, shift=4)
    if text:
        cv2.putText(out, text, (5, 15 + 5 * t), cv2.FONT_HERSHEY_SIMPLEX, 0.35 * t,
                    (0, 255, 255), max(1, t // 2), cv2.LINE_AA)
    return out


class Annotator:
    """Overlay writer: a folder of PNGs, or a video for .mp4/.avi/.mov/.mkv."""

    def __init__(self, out: str | Path, fps: float | None = None) -> None:
        self.out = Path(out)
        self.video = self.out.suffix.lower() in VIDEO_EXT
        self.fps = fps if fps else DEFAULT_VIDEO_FPS   # the source's frame rate when it has one
        self.writer: cv2.VideoWriter | None = None
        if not self.video:
            self.out.mkdir(parents=True, exist_ok=True)

    def add(self, key: str, image: np.ndarray | None, b: LaneBoundaries, text: str = "") -> None:
        if image is None:
            return
        img = draw(image, b, text)
        if not self.video:
            atomic_imwrite(self.out / annotation_name(key), img)
            return
        if self.writer is None:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            four = "mp4v" if self.out.suffix.lower() in (".mp4", ".m4v", ".mov") else "MJPG"
            self.size = (img.shape[1], img.shape[0])
            self.writer = cv2.VideoWriter(str(self.out), cv2.VideoWriter_fourcc(*four),
                                          self.fps, self.size)
            if not self.writer.isOpened():
                raise LaneError("cannot write video", self.out)
        if (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size)
        self.writer.write(img)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def read_lateral(rec: Path) -> dict[str, np.ndarray] | None:
    """groundtruth/lateral.csv of a kart recording as arrays, or None (a malformed file raises
    :class:`vo.errors.VOError` naming it and the line)."""
    from vo.sources.kartlog import read_csv_columns

    f = rec / "groundtruth" / "lateral.csv"
    if not f.is_file():
        return None
    cols = read_csv_columns(f)
    if not cols or not len(next(iter(cols.values()))):
        return None
    return cols


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write_json(path, obj)



"""Reading images for the lane commands (any frame source, a labels file, one image, a video)
and writing detections / overlays. The edges of the package: everything else is pure."""

from __future__ import annotations

import csv
import logging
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
from vo.fileio import atomic_imwrite, atomic_write_json

log = logging.getLogger(__name__)

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm"}
VIDEO_EXT = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm"}


@dataclass(frozen=True)
class Item:
    key: str                       # the "file" of the detections entry
    image: np.ndarray | None       # None when unreadable (then: no boundary)
    index: int


def is_recording(path: Path) -> bool:
    return path.is_dir() and (path / "recording.json").is_file()


def open_frames(path: Path, cam: str = "centre") -> Any:
    """A vo.sources frame source; kart recordings open camera ``cam``."""
    from vo.sources import detect_source_type, open_source

    kind = detect_source_type(path)
    if kind == "kartlog":
        return open_source(path, cam=cam)
    return open_source(path)


def iter_items(source: str | Path, cam: str = "centre", max_frames: int | None = None,
               ) -> tuple[Iterator[Item], int | None, Any]:
    """(items, count or None, the frame source or None) for any supported SOURCE."""
    p = Path(source)
    if not p.exists():
        raise LaneError("no such file or folder", p)
    if p.is_file() and p.suffix.lower() == ".json":
        entries, base = load_labels(p)
        entries = entries[:max_frames] if max_frames else entries

        def from_labels() -> Iterator[Item]:
            for i, e in enumerate(entries):
                img = cv2.imread(str(base / e["file"]), cv2.IMREAD_COLOR)
                if img is None:
                    log.warning("%s: cannot read image", base / e["file"])
                yield Item(e["file"], img, i)

        return from_labels(), len(entries), None
    if p.is_file() and p.suffix.lower() in IMAGE_EXT:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise LaneError("cannot read image", p)
        return iter([Item(p.name, img, 0)]), 1, None
    if p.is_file() and p.suffix.lower() in VIDEO_EXT:
        cap = cv2.VideoCapture(str(p))
        if not cap.isOpened():
            raise LaneError("cannot open video", p)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None

        def from_video() -> Iterator[Item]:
            i = 0
            try:
                while max_frames is None or i < max_frames:
                    ok, img = cap.read()
                    if not ok:
                        break
                    yield Item(f"{p.name}#{i:06d}", img, i)
                    i += 1
            finally:
                cap.release()

        return from_video(), (min(n, max_frames) if n and max_frames else n), None
    try:
        src = open_frames(p, cam)
    except KartvoError as e:
        raise LaneError(f"not a frame source, labels file, image or video ({e.message})",
                        p) from None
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
            yield Item(names.get(fr.index, f"frame_{fr.index:06d}"), fr.image, fr.index)

    n = len(src)
    return from_source(), (min(n, max_frames) if max_frames else n), src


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

    def __init__(self, out: str | Path, fps: float = 10.0) -> None:
        self.out = Path(out)
        self.video = self.out.suffix.lower() in VIDEO_EXT
        self.fps = fps
        self.writer: cv2.VideoWriter | None = None
        if not self.video:
            self.out.mkdir(parents=True, exist_ok=True)

    def add(self, key: str, image: np.ndarray | None, b: LaneBoundaries, text: str = "") -> None:
        if image is None:
            return
        img = draw(image, b, text)
        if not self.video:
            name = key.replace("/", "_").replace("#", "_")
            atomic_imwrite(self.out / f"{Path(name).stem}.png", img)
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
    """groundtruth/lateral.csv of a kart recording as arrays, or None."""
    f = rec / "groundtruth" / "lateral.csv"
    if not f.is_file():
        return None
    with open(f, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write_json(path, obj)



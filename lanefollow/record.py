"""Crash-safe recording of a drive, in the kart-log layout that ``vo.sources`` reads.

```
REC/recording.json     {"format": "kartvo-recording/1", "cameras": [...], "fps", "synthetic": false,
                        "recorder": "kartvo drive", ...}   written first
REC/<cam>/intrinsics.json, REC/<cam>/images/NNNNNN.png     one folder per camera
REC/controls.csv       index,timestamp,steer,throttle,brake     (numeric: what vo.sources reads)
REC/decisions.csv      index,timestamp,state,source,latency_ms,reason   (why each command)
REC/COMPLETE           written on a clean stop only
```

The control path hands :meth:`Recorder.offer` a tick and its frames; it never blocks (a bounded
queue, a full queue drops the set and counts it). A writer thread writes the images atomically
(temporary file + rename: never a torn image) and then the CSV rows; the rows are written with
one ``os.write`` per flush (no torn line) and ``fsync``-ed every ``flush_s`` (0.5 s), so a crash
or ``kill -9`` loses at most the rows of the last flush interval plus the short queue: < 1 s.
An image without its CSV row is skipped by the reader.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lanefollow import LaneError
from lanefollow.parts import BoundedQueue
from vo.fileio import atomic_imwrite, atomic_write_json

log = logging.getLogger(__name__)

FORMAT = "kartvo-recording/1"
CONTROLS_HEADER = "index,timestamp,steer,throttle,brake\n"
DECISIONS_HEADER = "index,timestamp,state,source,latency_ms,reason\n"
# fast PNG (as vo.sim.record: Huffman-only deflate, SUB filter: ~3x faster than zlib level 1)
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
              cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
if hasattr(cv2, "IMWRITE_PNG_FILTER"):
    PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def check_output_dir(out: Path) -> Path:
    """An empty or new folder for a recording; LaneError before any work starts otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise LaneError("recording output exists and is not a folder", out)
    if out.is_dir() and any(out.iterdir()):
        raise LaneError("recording folder is not empty (choose a new one)", out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.exists():
        raise LaneError("parent folder of the recording does not exist", parent)
    if not os.access(parent, os.W_OK):
        raise LaneError("cannot write into the parent folder of the recording", parent)
    return out


def _intrinsics(cam: Any) -> dict[str, Any]:
    if isinstance(cam, dict):
        return dict(cam)
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width,
            "height": cam.height, "distortion": list(getattr(cam, "dist", ()) or ()),
            "model": "pinhole"}


class _Appender:
    """Lines appended to a file with one os.write per flush, fsync-ed."""

    def __init__(self, path: Path, header: str) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self.pending: list[str] = []
        os.write(self.fd, header.encode("utf-8"))
        os.fsync(self.fd)

    def add(self, line: str) -> None:
        self.pending.append(line)

    def flush(self) -> None:
        if self.pending:
            os.write(self.fd, "".join(self.pending).encode("utf-8"))
            self.pending.clear()
        os.fsync(self.fd)

    def close(self) -> None:
        self.flush()
        os.close(self.fd)


def _csv_text(value: str) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="").writerow([value])
    return buf.getvalue()


class Recorder:
    """Writes ticks and frames to ``out`` (see the module docstring). ``cameras`` maps a camera
    name to its intrinsics (a :class:`vo.camera.PinholeCamera` or an intrinsics dict)."""

    def __init__(self, out: str | Path, cameras: dict[str, Any], fps: float,
                 queue_size: int = 8, flush_s: float = 0.5,
                 meta: dict[str, Any] | None = None) -> None:
        self.out = check_output_dir(Path(out))
        self.cameras = dict(cameras)
        self.fps = float(fps)
        self.flush_s = float(flush_s)
        self.queue: BoundedQueue = BoundedQueue(queue_size)
        self.meta = dict(meta or {})
        self.written = 0
        self.errors = 0
        self._thread: threading.Thread | None = None
        self._controls: _Appender | None = None
        self._decisions: _Appender | None = None
        self._last_flush = 0.0

    @property
    def dropped(self) -> int:
        return self.queue.dropped

    def open(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.out / "recording.json", {
            "format": FORMAT, "cameras": list(self.cameras), "fps": self.fps, "synthetic": False,
            "recorder": "kartvo drive", "started_unix": round(time.time(), 3), **self.meta})
        for name, cam in self.cameras.items():
            (self.out / name / "images").mkdir(parents=True, exist_ok=True)
            atomic_write_json(self.out / name / "intrinsics.json", _intrinsics(cam))
        self._controls = _Appender(self.out / "controls.csv", CONTROLS_HEADER)
        self._decisions = _Appender(self.out / "decisions.csv", DECISIONS_HEADER)
        self._last_flush = time.monotonic()

    def start(self) -> Recorder:
        """Open the files and start the writer thread."""
        self.open()
        self._thread = threading.Thread(target=self._loop, name="kartvo-recorder", daemon=True)
        self._thread.start()
        return self

    def offer(self, item: tuple[Any, dict[str, np.ndarray | None]]) -> bool:
        """Queue (tick record, {camera: frame}) for writing; never blocks; False if dropped."""
        return self.queue.offer(item)

    def _loop(self) -> None:
        while True:
            item = self.queue.take(timeout=min(0.1, self.flush_s))
            if item is None and self.queue.closed:
                break
            if item is not None:
                try:
                    self.write(*item)
                except Exception:  # a full disk must not stop the kart: count and go on
                    self.errors += 1
                    log.exception("recording failed")
            if time.monotonic() - self._last_flush >= self.flush_s:
                self.flush()

    def write(self, rec: Any, frames: dict[str, np.ndarray | None]) -> None:
        """Write one tick now (the writer thread's work; also usable without the thread)."""
        assert self._controls is not None and self._decisions is not None
        for name, img in frames.items():
            if img is not None and name in self.cameras:
                atomic_imwrite(self.out / name / "images" / f"{rec.index:06d}.png", img,
                               PNG_PARAMS)
        self._controls.add(f"{rec.index},{rec.t:.6f},{rec.steer:.5f},{rec.throttle:.5f},"
                           f"{rec.brake:.5f}\n")
        self._decisions.add(f"{rec.index},{rec.t:.6f},{rec.state},{rec.source},"
                            f"{rec.latency_ms:.3f},{_csv_text(rec.reason)}\n")
        self.written += 1

    def flush(self) -> None:
        for a in (self._controls, self._decisions):
            if a is not None:
                a.flush()
        self._last_flush = time.monotonic()

    def close(self, complete: bool = True) -> None:
        """Drain the queue, flush, and (on a clean stop) write COMPLETE."""
        self.queue.close()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        else:
            while (item := self.queue.take(timeout=0)) is not None:
                self.write(*item)
        for a in (self._controls, self._decisions):
            if a is not None:
                a.close()
        self._controls = self._decisions = None
        if complete:
            (self.out / "COMPLETE").write_text(
                json.dumps({"ticks": self.written, "dropped": self.dropped}) + "\n",
                encoding="utf-8")

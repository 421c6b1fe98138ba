"""A video file (anything ``cv2.VideoCapture`` decodes) + a calibration.

The calibration is ``camera=`` (file, :class:`PinholeCamera` or ``"nominal:FOV"``), else a file
beside the video with the same stem (``clip.yaml``, ``clip.json``) or a known calibration
name in its folder. Timestamps come from ``CAP_PROP_POS_MSEC`` when the container gives them,
else ``frame / fps``. Frames are BGR (``grey=True`` converts). Decoding stops quietly at the
first frame that cannot be decoded (reported in ``skipped`` when the stated frame count was
not reached). ``len()`` is the container's frame count (after selection) until the video has
been read once, then the number actually decoded.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera, load_camera, nominal_camera, resolve_camera
from vo.errors import VOError
from vo.sources.base import Frame
from vo.sources.imageio import find_calibration, reject_unknown_options, select_positions

log = logging.getLogger("vo.sources.video")

VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".h264")


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_EXTS


class VideoSource:
    """Frames of a video file (see the module doc)."""

    def __init__(self, path: Path, camera: PinholeCamera, n_frames: int, fps: float,
                 sel: np.ndarray, grey: bool | None) -> None:
        self.path = path
        self.camera = camera
        self.fps = fps
        self.n_frames = n_frames
        self._sel = sel
        self.grey = grey
        self.skipped = 0
        self._decoded: list[tuple[int, float]] | None = None

    @property
    def groundtruth(self) -> None:
        return None

    def __len__(self) -> int:
        return len(self._decoded) if self._decoded is not None else len(self._sel)

    @property
    def timestamps(self) -> np.ndarray:
        if self._decoded is not None:
            return np.array([t for _, t in self._decoded])
        return self._sel / self.fps

    def __iter__(self) -> Iterator[Frame]:
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise VOError("cannot open video", self.path)
        wanted = {int(i): k for k, i in enumerate(self._sel)}
        order = sorted(wanted)
        last = order[-1] if order else -1
        decoded: dict[int, tuple[np.ndarray, float]] = {}
        in_order = list(self._sel) == order
        got: list[tuple[int, float]] = []
        try:
            i = 0
            while i <= last:
                if i not in wanted:
                    if not cap.grab():
                        break
                    i += 1
                    continue
                ok, img = cap.read()
                if not ok or img is None:
                    break
                ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = ms / 1000.0 if np.isfinite(ms) and (ms > 0 or i == 0) else i / self.fps
                if self.grey is True:
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                if in_order:
                    got.append((i, t))
                    yield Frame(i, float(t), img, self.camera, None)
                else:
                    decoded[i] = (img, t)
                i += 1
        finally:
            cap.release()
        if not in_order:
            for i in self._sel:
                if int(i) in decoded:
                    img, t = decoded[int(i)]
                    got.append((int(i), t))
                    yield Frame(int(i), float(t), img, self.camera, None)
        missing = len(self._sel) - len(got)
        if missing > 0:
            self.skipped = missing
            log.warning("%s: %d of %d selected frames could not be decoded (the container said "
                        "%d frames)", self.path, missing, len(self._sel), self.n_frames)
        self._decoded = got


def _find_camera(path: Path) -> Path | None:
    for ext in (".yaml", ".yml", ".json", ".xml"):
        c = path.with_suffix(ext)
        if c.is_file():
            return c
    return find_calibration(path.parent)


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         max_frames: int | None = None, stride: int = 1, indices: Sequence[int] | None = None,
         grey: bool | None = None,
         **kw) -> VideoSource:
    """Open a video file (see the module doc)."""
    import cv2

    reject_unknown_options(kw, "video")
    path = Path(path)
    if not path.is_file():
        raise VOError("expected a video file" if path.exists() else "video file not found", path)
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VOError("cannot open video (unknown codec or not a video)", path)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        if n <= 0:  # the container does not say: count by decoding
            n = 0
            while cap.grab():
                n += 1
    finally:
        cap.release()
    if n <= 0 or w <= 0 or h <= 0:
        raise VOError("video has no decodable frames", path)
    if not (fps > 0 and np.isfinite(fps)):
        log.warning("%s: frame rate unknown; assuming 30 fps", path)
        fps = 30.0
    if isinstance(camera, str) and camera.startswith("nominal"):
        try:
            fov = float(camera.split(":", 1)[1]) if ":" in camera else 60.0
        except ValueError:
            raise VOError(f"bad camera spec {camera!r}; expected nominal:<FOV deg>") from None
        cam = nominal_camera(w, h, fov)
    elif camera is not None:
        cam = resolve_camera(camera, (w, h))
    else:
        calib = _find_camera(path)
        if calib is None:
            raise VOError("no calibration beside the video (same-name .yaml/.json or "
                          "intrinsics.json / camera.yaml); pass camera= / --calib (a file, or "
                          "nominal:<FOV deg>)", path)
        cam = load_camera(calib, (w, h))
    assert cam is not None
    sel = select_positions(n, max_frames, stride, indices, path)
    return VideoSource(path, cam, n, fps, sel, grey)

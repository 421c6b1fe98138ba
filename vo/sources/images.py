"""A plain folder of images (sorted by name, naturally: img2 before img10) + a calibration.

The calibration is ``camera=`` (a :class:`PinholeCamera`, a calibration file, or
``"nominal:FOV"``), else a known calibration file in the folder or its parent
(``intrinsics.json``, ``camera.yaml``, ``calib.txt`` ...). Timestamps are ``index / fps``
(``fps=`` option; without it the frame index, in seconds). No ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sources.imageio import ImageSequence, list_images, pick_camera, reject_unknown_options


def detect(path: Path) -> bool:
    if not path.is_dir():
        return False
    try:
        return len(list_images(path)) > 0
    except VOError:
        return False


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         fps: float | None = None, max_frames: int | None = None, stride: int = 1,
         indices: Sequence[int] | None = None, grey: bool | None = None, **kw) -> ImageSequence:
    """Open a plain image folder (see the module doc)."""
    reject_unknown_options(kw, "images")
    path = Path(path)
    if not path.is_dir():
        raise VOError("expected a folder of images", path)
    files = list_images(path)
    if not files:
        raise VOError("no image files (png, jpg, ...) in this folder", path)
    cam = pick_camera(camera, files, path, path.parent)
    if fps is not None and not (float(fps) > 0):
        raise VOError(f"fps must be positive, got {fps}", path)
    times = np.arange(len(files), dtype=np.float64) / (float(fps) if fps else 1.0)
    return ImageSequence(path, cam, files, times, None, kind="images", max_frames=max_frames,
                         stride=stride, indices=indices, grey=grey)

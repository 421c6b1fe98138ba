"""The official TUM RGB-D layout.

```
rgbd_dataset_freiburg1_xyz/
  rgb.txt            "timestamp filename" per line (# comments), filenames relative to here
  rgb/1305031102.175304.png ...
  groundtruth.txt    TUM "t tx ty tz qx qy qz qw" at ~100 Hz, associated by timestamp
  intrinsics.json | camera.yaml | calib.txt ...   optional calibration beside it
```
Without a calibration file (or ``camera=``) the published TUM defaults for freiburg1/2/3 are
chosen from the folder name (``freiburg2`` / ``fr2`` ...) with a warning; the fr1 and fr2
images are distorted, the defaults carry the published distortion. Ground truth is
interpolated at the image times (see :mod:`vo.sources.folder`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.fileio import read_error
from vo.sources.folder import gt_from_tum
from vo.sources.imageio import (
    ImageSequence,
    find_calibration,
    first_image_size,
    pick_camera,
    reject_unknown_options,
)

log = logging.getLogger("vo.sources.tum")

# Published TUM RGB-D colour-camera calibrations (640x480), OpenCV order k1 k2 p1 p2 k3.
TUM_DEFAULTS: dict[str, PinholeCamera] = {
    "fr1": PinholeCamera(517.306408, 516.469215, 318.643040, 255.313989, 640, 480,
                         (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)),
    "fr2": PinholeCamera(520.908620, 521.007327, 325.141442, 249.701764, 640, 480,
                         (0.231222, -0.784899, -0.003257, -0.000105, 0.917205)),
    "fr3": PinholeCamera(535.4, 539.2, 320.1, 247.6, 640, 480),
}


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "rgb.txt").is_file()


def read_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """A TUM ``rgb.txt``: timestamps and file names."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise VOError(f"cannot read: {read_error(e)}", path) from None
    times: list[float] = []
    names: list[str] = []
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) < 2:
            raise VOError(f"line {lineno}: expected 'timestamp filename'", path)
        try:
            t = float(parts[0])
        except ValueError:
            raise VOError(f"line {lineno}: timestamp is not a number", path) from None
        if not np.isfinite(t):
            raise VOError(f"line {lineno}: non-finite timestamp", path)
        times.append(t)
        names.append(parts[1])
    if not times:
        raise VOError("no images listed", path)
    return np.asarray(times), names


def default_camera(path: Path) -> tuple[str, PinholeCamera] | None:
    """("frN", published intrinsics) chosen from the folder name, or None."""
    m = re.search(r"(?:freiburg|fr)([123])(?![0-9])", str(path.resolve()).lower())
    return (f"fr{m.group(1)}", TUM_DEFAULTS[f"fr{m.group(1)}"]) if m else None


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         max_frames: int | None = None, stride: int = 1, indices: Sequence[int] | None = None,
         grey: bool | None = None,
         **kw) -> ImageSequence:
    """Open a TUM RGB-D sequence folder (see the module doc)."""
    reject_unknown_options(kw, "tum")
    path = Path(path)
    if not (path / "rgb.txt").is_file():
        raise VOError("not a TUM RGB-D folder (no rgb.txt)", path)
    times, names = read_list(path / "rgb.txt")
    files = [path / n for n in names]
    order = np.argsort(times, kind="stable")
    if np.any(np.diff(times) < 0):
        log.warning("%s: timestamps not sorted; sorting", path / "rgb.txt")
        times = times[order]
        files = [files[i] for i in order]
    if camera is None and find_calibration(path) is None:
        found = default_camera(path)
        if found is None:
            raise VOError("no calibration beside rgb.txt and the folder name does not say "
                          "freiburg1/2/3; pass camera= / --calib", path)
        name, cam = found
        log.warning("%s: no calibration file; using the published TUM %s intrinsics", path, name)
        size = first_image_size(files)
        if size != cam.size:
            cam = cam.scaled(size[0] / cam.width)
    else:
        cam = pick_camera(camera, files, path)
    gt_poses = gt_mask = None
    if (path / "groundtruth.txt").is_file():
        gt_poses, gt_mask = gt_from_tum(path / "groundtruth.txt", times)
    return ImageSequence(path, cam, files, times, None, gt_poses, gt_mask, kind="tum",
                         max_frames=max_frames, stride=stride, indices=indices, grey=grey)

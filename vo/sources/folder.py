"""The shared-data folder layout (``../shared/data/kitti06_vo``, ``tum_fr1_rpy_vo``, ...).

```
SEQ/
  images/000000.png ...   frame index = the number in the file name
  intrinsics.json         (or calib.txt: KITTI P0, size taken from the images)
  times.txt               optional, seconds, one line per frame
  frames.csv              optional, index,timestamp[,original_filename]
  poses.txt               optional GT, KITTI 3x4 per line, line i = frame i
  groundtruth.txt         optional GT, TUM, associated to frame timestamps
```
Timestamps: ``times.txt``, else ``frames.csv``, else frame index / ``fps_nominal`` from
``intrinsics.json`` (else the frame index itself). Ground truth: ``poses.txt`` must have one
line per frame number 0..max (fewer or more is an error); ``groundtruth.txt`` (TUM) is
interpolated at the frame times (slerp between samples at most 0.1 s apart, else the nearest
sample within 20 ms); frames with no GT sample near enough get none (with a warning).
"""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.fileio import read_error
from vo.sources.imageio import (
    ImageSequence,
    list_images,
    pick_camera,
    reject_unknown_options,
)
from vo.trajectory import Trajectory

log = logging.getLogger("vo.sources.folder")

GT_MAX_GAP = 0.1   # s: interpolate between GT samples at most this far apart
GT_MAX_DT = 0.02   # s: otherwise take the nearest GT sample if within this


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "images").is_dir() and (
        (path / "intrinsics.json").is_file() or (path / "calib.txt").is_file())


def read_times(path: Path) -> np.ndarray:
    """A ``times.txt``: one number (seconds) per line."""
    vals: list[float] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise VOError(f"cannot read timestamps: {read_error(e)}", path) from None
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = float(s.split()[0])
        except ValueError:
            raise VOError(f"line {lineno}: not a number", path) from None
        if not np.isfinite(v):
            raise VOError(f"line {lineno}: non-finite timestamp", path)
        vals.append(v)
    return np.asarray(vals, dtype=np.float64)


def read_frames_csv(path: Path) -> dict[int, float]:
    """``frames.csv``: ``index,timestamp[,...]`` with a header line."""
    out: dict[int, float] = {}
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise VOError(f"cannot read frames.csv: {read_error(e)}", path) from None
    for lineno, row in enumerate(rows, start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        if lineno == 1 and not row[0].strip().lstrip("-").isdigit():
            continue  # header
        try:
            idx, t = int(row[0]), float(row[1])
        except (ValueError, IndexError):
            raise VOError(f"line {lineno}: expected index,timestamp", path) from None
        if not np.isfinite(t):
            raise VOError(f"line {lineno}: non-finite timestamp", path)
        out[idx] = t
    return out


def frame_numbers(files: list[Path]) -> np.ndarray | None:
    """Frame numbers from file names like ``000012.png`` (None if not all numeric)."""
    if not all(f.stem.isdigit() and len(f.stem) < 16 for f in files):
        return None
    ids = np.array([int(f.stem) for f in files], dtype=np.int64)
    if len(set(ids.tolist())) != len(ids):
        return None
    return ids


def gt_from_kitti_poses(poses_file: Path, ids: np.ndarray, what: str = "images",
                        allow_extra: bool = False) -> np.ndarray:
    """GT poses for frame numbers ``ids`` from a KITTI poses file, with count checks.

    The file must have one pose per frame 0..max(ids); with ``allow_extra`` it may have more
    (a partial copy of a sequence), which is logged.
    """
    gt = Trajectory.from_kitti(poses_file)
    need = int(ids.max()) + 1
    if allow_extra and len(gt) > need:
        log.warning("%s: %d poses, only frames 0..%d present", poses_file, len(gt), need - 1)
    elif len(gt) != need:
        raise VOError(f"{len(gt)} poses but the {what} run to frame {need - 1} "
                      f"({len(ids)} frames): poses and frames do not match", poses_file)
    return gt.poses[ids]


def gt_from_tum(gt_file: Path, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GT poses at ``times`` from a TUM file; (poses N×4×4 with identity where missing, mask)."""
    gt = Trajectory.from_tum(gt_file, strict=True)  # interpolated at the frame times
    found, mask = gt.interpolate(times, max_gap=GT_MAX_GAP, max_dt=GT_MAX_DT)
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    poses[mask] = found.poses
    if not mask.any():
        raise VOError(f"no ground-truth sample within {GT_MAX_DT * 1000:.0f} ms of any frame "
                      f"(GT {gt.timestamps.min():.3f}..{gt.timestamps.max():.3f} s, frames "
                      f"{times.min():.3f}..{times.max():.3f} s)", gt_file)
    if not mask.all():
        log.warning("%s: %d of %d frames have no ground truth near their timestamp", gt_file,
                    int((~mask).sum()), len(mask))
    return poses, mask


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         max_frames: int | None = None, stride: int = 1, indices: Sequence[int] | None = None,
         grey: bool | None = None,
         **kw) -> ImageSequence:
    """Open a shared-data style folder (see the module doc)."""
    reject_unknown_options(kw, "folder")
    path = Path(path)
    if not path.is_dir():
        raise VOError("expected a folder with images/ and intrinsics.json", path)
    img_dir = path / "images"
    files = list_images(img_dir)
    if not files:
        raise VOError("no images in the images/ folder", img_dir)
    ids = frame_numbers(files)
    if ids is None:
        ids = np.arange(len(files))
    elif len(ids) and int(ids.max()) + 1 != len(files):
        log.warning("%s: %d image(s) missing from the numbering 0..%d", img_dir,
                    int(ids.max()) + 1 - len(files), int(ids.max()))
    cam = pick_camera(camera, files, path)

    meta: dict = {}
    if (path / "intrinsics.json").is_file():
        try:
            meta = json.loads((path / "intrinsics.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            meta = {}
    times: np.ndarray
    if (path / "times.txt").is_file():
        t_all = read_times(path / "times.txt")
        if len(t_all) != int(ids.max()) + 1:
            raise VOError(f"{len(t_all)} timestamps but the images run to frame {int(ids.max())}"
                          f" ({len(files)} images)", path / "times.txt")
        times = t_all[ids]
    elif (path / "frames.csv").is_file():
        table = read_frames_csv(path / "frames.csv")
        missing = [int(i) for i in ids if int(i) not in table]
        if missing:
            raise VOError(f"no timestamp for frame {missing[0]} ({len(missing)} frames missing)",
                          path / "frames.csv")
        times = np.array([table[int(i)] for i in ids], dtype=np.float64)
    else:
        fps = meta.get("fps_nominal") if isinstance(meta, dict) else None
        ok = isinstance(fps, int | float) and not isinstance(fps, bool) and 0 < fps < 1e6
        times = ids.astype(np.float64) / (float(fps) if ok else 1.0)

    gt_poses = gt_mask = None
    if (path / "poses.txt").is_file():
        gt_poses = gt_from_kitti_poses(path / "poses.txt", ids)
    elif (path / "groundtruth.txt").is_file():
        if not ((path / "times.txt").is_file() or (path / "frames.csv").is_file()):
            raise VOError("TUM groundtruth.txt needs frame timestamps (frames.csv or times.txt)",
                          path / "groundtruth.txt")
        gt_poses, gt_mask = gt_from_tum(path / "groundtruth.txt", times)
    return ImageSequence(path, cam, files, times, ids, gt_poses, gt_mask, kind="folder",
                         max_frames=max_frames, stride=stride, indices=indices, grey=grey)

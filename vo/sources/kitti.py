"""The official KITTI odometry layout.

```
ROOT/
  sequences/XX/image_0/000000.png ...   (image_1 right grey, image_2/3 colour)
  sequences/XX/calib.txt                P0: ... P1: ... P2: ... P3: ... Tr: ...
  sequences/XX/times.txt
  poses/XX.txt                          GT (sequences 00-10 only), KITTI 3x4 per line
```
Open the dataset root with ``sequence="06"`` (``--sequence``), or the sequence folder itself.
``cam=0`` (default) reads ``image_0`` with ``P0``; ``cam=2`` reads ``image_2`` with ``P2``
(GT poses are those of cam 0, so they are attached for cam 0 only).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera, camera_from_kitti_text
from vo.errors import VOError
from vo.fileio import read_error
from vo.sources.folder import frame_numbers, gt_from_kitti_poses, read_times
from vo.sources.imageio import (
    ImageSequence,
    first_image_size,
    list_images,
    pick_camera,
    reject_unknown_options,
)

log = logging.getLogger("vo.sources.kitti")


def _is_sequence(p: Path) -> bool:
    return p.is_dir() and (p / "calib.txt").is_file() and any(
        (p / f"image_{c}").is_dir() for c in range(4))


def detect(path: Path) -> bool:
    if _is_sequence(path):
        return True
    seqs = path / "sequences"
    return path.is_dir() and seqs.is_dir() and any(_is_sequence(s) for s in seqs.iterdir())


def resolve_sequence(path: Path, sequence: str | int | None) -> Path:
    """The sequence folder for ``path`` (root or sequence folder) and ``sequence``."""
    if _is_sequence(path):
        if sequence is not None and path.name != _seq_name(sequence):
            raise VOError(f"this is sequence {path.name}, not {_seq_name(sequence)}", path)
        return path
    seqs = path / "sequences"
    if not seqs.is_dir():
        raise VOError("not a KITTI odometry folder (no sequences/ and no calib.txt + image_0/)",
                      path)
    available = sorted(s.name for s in seqs.iterdir() if _is_sequence(s))
    if sequence is None:
        if len(available) == 1:
            return seqs / available[0]
        raise VOError(f"several sequences here ({', '.join(available)}); choose one with "
                      "sequence= (--sequence)", path)
    seq = seqs / _seq_name(sequence)
    if not _is_sequence(seq):
        raise VOError(f"no sequence {_seq_name(sequence)} (have: {', '.join(available)})", seqs)
    return seq


def _seq_name(sequence: str | int) -> str:
    s = str(sequence)
    return s.zfill(2) if s.isdigit() else s


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *,
         sequence: str | int | None = None, cam: int = 0, max_frames: int | None = None,
         stride: int = 1, indices: Sequence[int] | None = None, grey: bool | None = None,
         **kw) -> ImageSequence:
    """Open a KITTI odometry sequence (see the module doc)."""
    reject_unknown_options(kw, "kitti")
    seq = resolve_sequence(Path(path), sequence)
    if cam not in (0, 1, 2, 3):
        raise VOError(f"KITTI camera must be 0-3, got {cam}")
    img_dir = seq / f"image_{cam}"
    files = list_images(img_dir)
    if not files:
        raise VOError("no images", img_dir)
    ids = frame_numbers(files)
    if ids is None:
        raise VOError("KITTI image names must be frame numbers (000000.png ...)", img_dir)
    if camera is None:
        calib = seq / "calib.txt"
        try:
            text = calib.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise VOError(f"cannot read: {read_error(e)}", calib) from None
        cam_model = camera_from_kitti_text(text, calib, first_image_size(files), f"P{cam}")
    else:
        cam_model = pick_camera(camera, files, seq)
    times_file = seq / "times.txt"
    if times_file.is_file():
        t_all = read_times(times_file)
        if len(t_all) <= int(ids.max()):
            raise VOError(f"{len(t_all)} timestamps but the images run to frame {int(ids.max())}",
                          times_file)
        if len(t_all) != int(ids.max()) + 1:
            log.warning("%s: %d timestamps for frames 0..%d", times_file, len(t_all),
                        int(ids.max()))
        times = t_all[ids]
    else:
        log.warning("%s: no times.txt; assuming 10 Hz", seq)
        times = ids / 10.0
    gt = None
    poses_file = seq.parent.parent / "poses" / f"{seq.name}.txt"
    if not poses_file.is_file():
        poses_file = seq / "poses.txt"
    if poses_file.is_file():
        if cam == 0:
            gt = gt_from_kitti_poses(poses_file, ids, allow_extra=True)
        else:
            log.warning("%s: GT poses are of camera 0; not attached to camera %d", poses_file, cam)
    return ImageSequence(seq, cam_model, files, np.asarray(times, np.float64), ids, gt,
                         kind="kitti", max_frames=max_frames, stride=stride, indices=indices,
                         grey=grey)

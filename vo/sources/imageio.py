"""What the image-file sources share: listing and reading images, frame selection, and
:class:`ImageSequence`, the source object they all return.

Images are yielded as stored: a grey PNG gives an H×W ``uint8`` array, a colour file an H×W×3
BGR array (OpenCV order; an alpha channel is dropped). ``grey=True`` converts colour to grey,
``grey=False`` converts grey to BGR. 16-bit images stay 16-bit.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera, nominal_camera, resolve_camera
from vo.errors import VOError
from vo.sources.base import Frame
from vo.trajectory import Trajectory

log = logging.getLogger("vo.sources")

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
CALIB_NAMES = ("intrinsics.json", "camera.yaml", "camera.yml", "camera_info.yaml", "calib.yaml",
               "calibration.yaml", "camera.json", "sensor.yaml", "calib.txt")


def natural_key(name: str) -> list:
    """Sort key that orders ``img2`` before ``img10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, in natural name order (hidden files ignored)."""
    try:
        files = [f for f in folder.iterdir()
                 if f.suffix.lower() in IMAGE_EXTS and not f.name.startswith(".")]
    except FileNotFoundError:
        raise VOError("image folder not found", folder) from None
    except NotADirectoryError:
        raise VOError("expected an image folder", folder) from None
    except OSError as e:
        raise VOError(f"cannot list image folder: {e.strerror or e}", folder) from None
    return sorted(files, key=lambda f: natural_key(f.name))


MIN_IMAGE_SIDE = 8  # px: anything smaller is no camera frame (a 3x2 render, a broken export)


def decode_image(path: Path, grey: bool | None = None) -> tuple[np.ndarray | None, str]:
    """(the image at ``path`` as :func:`read_image` gives it, "") or (None, why it cannot be
    used: missing, empty, not decodable, too small)."""
    import cv2

    from vo.fileio import NOT_REGULAR, is_special_file

    if is_special_file(Path(path)):
        return None, NOT_REGULAR
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except FileNotFoundError:
        return None, "image file not found"
    except IsADirectoryError:
        return None, "is a folder"
    except OSError as e:
        return None, f"cannot be read ({e.strerror or e})"
    if data.size == 0:
        return None, "empty file (0 bytes)"
    try:
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as e:  # e.g. a header claiming more pixels than OpenCV allows
        why = "claims more pixels than OpenCV reads" if "MAX_IMAGE_PIXELS" in str(e) else \
            "cannot be decoded"
        return None, f"{why} (not an image, truncated or corrupt)"
    if img is None or img.size == 0:
        return None, "cannot be decoded (not an image, truncated or corrupt)"
    if min(img.shape[:2]) < MIN_IMAGE_SIDE:
        return None, (f"image is {img.shape[1]}x{img.shape[0]} px, too small for a camera frame "
                      f"(at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE})")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim == 3 and img.shape[2] != 3:
        return None, f"image has {img.shape[2]} channels (expected 1, 3 or 4)"
    if grey is True and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif grey is False and img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img, ""


def read_image(path: Path, grey: bool | None = None) -> np.ndarray | None:
    """The image at ``path`` (see the module doc for colour handling), or ``None`` if unreadable
    (:func:`decode_image` says why)."""
    return decode_image(path, grey)[0]


def first_image_size(files: Sequence[Path]) -> tuple[int, int]:
    """(width, height) of the first readable image in ``files``."""
    first_why = ""
    for f in files[:20]:
        img, why = decode_image(f)
        if img is not None:
            return int(img.shape[1]), int(img.shape[0])
        first_why = first_why or why
    n = min(len(files), 20)
    raise VOError(f"{first_why}; none of the first images can be read ({n} tried)",
                  files[0] if files else None)


class SkipLog:
    """Warnings for unreadable frames that do not flood: the first one names the file and the
    reason, later ones are counted and summed up once by :meth:`summary`."""

    def __init__(self, logger: logging.Logger) -> None:
        self.log = logger
        self.count = 0
        self.first: tuple[Path, str] | None = None

    def skip(self, f: Path, why: str, frame: int | None = None) -> None:
        self.count += 1
        if self.first is None:
            self.first = (f, why)
            at = "" if frame is None else f" (frame {frame})"
            self.log.warning("%s: %s, skipped%s", f, why, at)
        else:
            self.log.debug("%s: %s, skipped", f, why)

    def summary(self, total: int, where: Path) -> None:
        """At the end of a pass: raise if nothing was readable, else one warning for the rest."""
        if self.count and self.count >= total and self.first is not None:
            f, why = self.first
            raise VOError(f"none of the {total} images could be read (first: {f.name}: {why})",
                          where)
        if self.count > 1:
            self.log.warning("%s: %d of %d images skipped as unreadable", where, self.count,
                             total)


def find_calibration(*folders: Path) -> Path | None:
    """The first calibration file with a known name in ``folders`` (in order)."""
    for folder in folders:
        for name in CALIB_NAMES:
            f = folder / name
            if f.is_file():
                return f
    return None


def pick_camera(camera: PinholeCamera | str | Path | None, files: Sequence[Path],
                *beside: Path, what: str = "") -> PinholeCamera:
    """The ``camera`` override, else a calibration file found in ``beside``; size from images.

    ``camera`` may be a :class:`PinholeCamera`, a calibration file, or ``"nominal:FOV"`` (a
    distortion-free camera with that horizontal field of view in degrees).
    """
    if isinstance(camera, PinholeCamera):
        return camera
    if isinstance(camera, str) and camera.startswith("nominal"):
        w, h = first_image_size(files)
        try:
            fov = float(camera.split(":", 1)[1]) if ":" in camera else 60.0
        except ValueError:
            raise VOError(f"bad camera spec {camera!r}; expected nominal:<horizontal FOV deg>") \
                from None
        return nominal_camera(w, h, fov)
    if camera is not None:
        return resolve_camera(camera, first_image_size(files))  # type: ignore[return-value]
    calib = find_calibration(*beside)
    if calib is None:
        where = ", ".join(str(b) for b in beside)
        raise VOError(f"no calibration found beside the images (looked for "
                      f"{', '.join(CALIB_NAMES)} in {where}); pass camera= / --calib "
                      "(a calibration file, or nominal:<FOV deg>)", beside[0] if beside else None)
    size = None
    if calib.suffix == ".txt":
        size = first_image_size(files)
    return resolve_camera(calib, size)  # type: ignore[return-value]


def select_positions(n: int, max_frames: int | None = None, stride: int = 1,
                     indices: Sequence[int] | np.ndarray | None = None,
                     path: Path | None = None) -> np.ndarray:
    """Positions (0..n-1) to read: ``indices`` or every ``stride``-th, at most ``max_frames``.

    ``indices`` are positions in the full sequence, kept in the given order; out-of-range ones
    raise :class:`VOError`.
    """
    try:
        stride = int(stride)
    except (TypeError, ValueError):
        raise VOError(f"stride must be a whole number, got {stride!r}", path) from None
    if stride < 1:
        raise VOError(f"stride must be >= 1, got {stride}", path)
    if indices is not None:
        try:
            sel = np.asarray(indices, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise VOError("indices must be whole numbers", path) from None
        bad = sel[(sel < 0) | (sel >= n)]
        if len(bad):
            raise VOError(f"frame index {int(bad[0])} out of range (the source has {n} frames)",
                          path)
        sel = sel[::stride]
    else:
        sel = np.arange(0, n, stride, dtype=np.int64)
    if max_frames is not None:
        if int(max_frames) < 0:
            raise VOError(f"max_frames must be >= 0, got {max_frames}", path)
        sel = sel[: int(max_frames)]
    return sel


def reject_unknown_options(kw: dict, kind: str) -> None:
    if kw:
        raise VOError(f"unknown option(s) for a {kind} source: {', '.join(sorted(kw))}")


class ImageSequence:
    """A frame source over a list of image files.

    ``frame_ids[i]`` is the frame index (``Frame.index``) of ``files[i]``; ``gt_poses`` (N×4×4,
    camera-to-world) with ``gt_mask`` marking the frames that have ground truth. Options select
    frames (``max_frames``, ``stride``, ``indices`` = positions in the full list). Unreadable
    images are skipped with a warning naming the file and counted in ``skipped``; once one has
    been found, ``len()``, ``groundtruth``, ``timestamps`` and ``controls`` leave it out too, so
    they always describe the frames iteration yields.
    """

    def __init__(self, path: Path, camera: PinholeCamera, files: Sequence[Path],
                 timestamps: np.ndarray, frame_ids: np.ndarray | None = None,
                 gt_poses: np.ndarray | None = None, gt_mask: np.ndarray | None = None,
                 controls: dict[str, np.ndarray] | None = None, *, kind: str = "image",
                 max_frames: int | None = None, stride: int = 1,
                 indices: Sequence[int] | np.ndarray | None = None,
                 grey: bool | None = None) -> None:
        n = len(files)
        if n == 0:
            raise VOError("no images found", path)
        self.path = Path(path)
        self.camera = camera
        self.kind = kind
        self.grey = grey
        sel = select_positions(n, max_frames, stride, indices, path)
        self._files = [Path(files[i]) for i in sel]
        self._times = np.asarray(timestamps, dtype=np.float64)[sel]
        ids = np.arange(n) if frame_ids is None else np.asarray(frame_ids, dtype=np.int64)
        self._ids = ids[sel]
        self._gt = None if gt_poses is None else np.asarray(gt_poses, dtype=np.float64)[sel]
        if self._gt is not None:
            mask = np.ones(n, bool) if gt_mask is None else np.asarray(gt_mask, bool)
            self._gt_mask = mask[sel]
        else:
            self._gt_mask = np.zeros(len(sel), bool)
        self._controls = None if controls is None else {
            k: np.asarray(v)[sel] for k, v in controls.items()}
        self._bad: set[int] = set()
        self.skipped_files: list[Path] = []
        self._size_checked = False

    # ---- the source protocol ---------------------------------------------------------------
    @property
    def skipped(self) -> int:
        """How many images were unreadable (skipped with a warning) so far."""
        return len(self._bad)

    def _keep(self) -> np.ndarray:
        keep = np.ones(len(self._files), bool)
        if self._bad:
            keep[list(self._bad)] = False
        return keep

    def __len__(self) -> int:
        return int(self._keep().sum())

    @property
    def frame_indices(self) -> np.ndarray:
        """``Frame.index`` of every frame iteration yields (skipped ones left out)."""
        return self._ids[self._keep()]

    @property
    def timestamps(self) -> np.ndarray:
        return self._times[self._keep()]

    @property
    def requested_timestamps(self) -> np.ndarray:
        """Timestamps of every selected frame, unreadable ones included (so an output can hold
        one pose per input frame)."""
        return self._times.copy()

    @property
    def files(self) -> list[Path]:
        return [f for f, k in zip(self._files, self._keep(), strict=True) if k]

    @property
    def groundtruth(self) -> Trajectory | None:
        """Camera-to-world GT of the frames that have it, in iteration order (None if none)."""
        if self._gt is None:
            return None
        m = self._keep() & self._gt_mask
        if not m.any():
            return None
        return Trajectory(self._times[m], self._gt[m])

    @property
    def controls(self) -> dict[str, np.ndarray] | None:
        if self._controls is None:
            return None
        k = self._keep()
        return {name: v[k] for name, v in self._controls.items()}

    def _check_size(self, img: np.ndarray, f: Path) -> None:
        self._size_checked = True
        h, w = img.shape[:2]
        if (w, h) != self.camera.size:
            log.warning("%s: image is %dx%d but the calibration is for %dx%d", f, w, h,
                        *self.camera.size)

    def read(self, i: int, skips: SkipLog | None = None) -> Frame | None:
        """Frame at selection position ``i`` (None if its image cannot be read)."""
        f = self._files[i]
        img, why = decode_image(f, self.grey)
        if img is None:
            if i not in self._bad:
                self._bad.add(i)
                self.skipped_files.append(f)
                (skips or SkipLog(log)).skip(f, why, int(self._ids[i]))
            return None
        if not self._size_checked:
            self._check_size(img, f)
        gt = self._gt[i].copy() if self._gt is not None and self._gt_mask[i] else None
        return Frame(int(self._ids[i]), float(self._times[i]), img, self.camera, gt)

    def __iter__(self) -> Iterator[Frame]:
        skips = SkipLog(log)
        for i in range(len(self._files)):
            fr = self.read(i, skips)
            if fr is not None:
                yield fr
        skips.summary(len(self._files), self.path)

    def __repr__(self) -> str:
        return f"<{self.kind} source {self.path} ({len(self)} frames, {self.camera.size})>"

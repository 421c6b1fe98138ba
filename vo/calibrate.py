"""Chessboard camera calibration (OpenCV): detect corners, refine, ``calibrateCamera``.

Boards that cannot be detected are skipped and reported. Images whose size differs from the
most common size by at most ``SIZE_TOLERANCE_PX`` pixels in each direction (the Udacity set
has two 1281×721 images among 1280×720) are used as they are: their corners are measured in
their own pixel grid and the extra row/column is taken to be at the right/bottom edge, which
moves no corner (if such an image was instead rescaled by 1281/1280, the corners would be
off by at most 0.5 px at the far edge, below the detection noise of a blurred JPEG board).
Images further off are skipped, as they cannot come from the same camera mode.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sources.imageio import IMAGE_EXTS, decode_image, natural_key

log = logging.getLogger("vo.calibrate")

SIZE_TOLERANCE_PX = 2


@dataclass(frozen=True)
class CalibrationResult:
    camera: PinholeCamera
    rms: float                          # RMS reprojection error over all corners, pixels
    used: list[Path]
    skipped: dict[Path, str]            # file -> reason
    per_image_rms: dict[Path, float] = field(default_factory=dict)
    board: tuple[int, int] = (9, 6)
    square: float = 1.0


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6): inner corners per row and per column."""
    try:
        a, b = text.lower().replace("*", "x").split("x")
        cols, rows = int(a), int(b)
    except ValueError:
        raise VOError(f"board must look like 9x6 (inner corners), got {text!r}") from None
    if cols < 2 or rows < 2:
        raise VOError(f"a board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def collect_images(inputs: Sequence[str | Path]) -> list[Path]:
    """Image files from files and folders, in natural name order."""
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            files += sorted((f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS),
                            key=lambda f: natural_key(f.name))
        elif p.is_file():
            files.append(p)
        else:
            raise VOError("no such image file or folder", p)
    if not files:
        raise VOError("no images to calibrate from", Path(inputs[0]) if inputs else None)
    return files


def find_corners(grey: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel chessboard corners (N×2, float32) or ``None`` if the board is not found."""
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, board, flags=flags)
    if not ok or corners is None:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    corners = cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float32)


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    cols, rows = board
    g = np.zeros((rows * cols, 3), np.float32)
    g[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return g


def calibrate(images: Sequence[str | Path], board: tuple[int, int] = (9, 6),
              square: float = 1.0, min_views: int = 3) -> CalibrationResult:
    """Calibrate from chessboard photos; ``square`` is the square size (sets the unit)."""
    import cv2

    if not (square > 0 and np.isfinite(square)):
        raise VOError(f"square size must be positive, got {square}")
    files = collect_images(images)
    skipped: dict[Path, str] = {}
    found: list[tuple[Path, np.ndarray, tuple[int, int]]] = []
    unreadable: list[tuple[Path, str]] = []
    for f in files:
        img, why = decode_image(f, grey=True)
        if img is None:
            skipped[f] = f"unreadable image: {why}"
            unreadable.append((f, why))
            continue
        if img.dtype != np.uint8:
            img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        corners = find_corners(img, board)
        if corners is None:
            skipped[f] = f"no {board[0]}x{board[1]} board found"
            continue
        found.append((f, corners, (img.shape[1], img.shape[0])))
    # one warning per kind of problem, not one per image
    if unreadable:
        f0, why0 = unreadable[0]
        if len(unreadable) == len(files):
            raise VOError(f"{why0}; none of the {len(files)} image(s) can be read", f0)
        log.warning("%d of %d images cannot be read, skipped (first: %s: %s)", len(unreadable),
                    len(files), f0, why0)
    hint = (f"--board gives the INNER corners per row x per column: a board of 10x7 squares "
            f"has 9x6; try the other count or {board[1]}x{board[0]}")
    no_board = [f for f, why in skipped.items() if why.startswith("no ")]
    if not found:
        raise VOError(f"no {board[0]}x{board[1]} chessboard found in any of {len(files)} images "
                      f"({hint})", Path(files[0]).parent)
    if no_board:
        log.warning("no %dx%d chessboard found in %d of %d images, skipped (first: %s); %s",
                    *board, len(no_board), len(files), no_board[0].name, hint)
    size = Counter(s for _, _, s in found).most_common(1)[0][0]
    views = []
    for f, c, s in found:
        dw, dh = abs(s[0] - size[0]), abs(s[1] - size[1])
        if dw > SIZE_TOLERANCE_PX or dh > SIZE_TOLERANCE_PX:
            skipped[f] = f"image is {s[0]}x{s[1]}, the others {size[0]}x{size[1]}"
            log.warning("%s: size %dx%d differs from %dx%d, skipped", f, *s, *size)
            continue
        if (dw, dh) != (0, 0):
            log.info("%s: %dx%d, used with the %dx%d images (extra pixels at the edge)", f,
                     *s, *size)
        views.append((f, c))
    if len(views) < min_views:
        extra = f" ({len(no_board)} images without a {board[0]}x{board[1]} board: {hint})" \
            if no_board else ""
        raise VOError(f"only {len(views)} usable board view(s); need at least {min_views}{extra}",
                      Path(files[0]).parent)
    obj = board_points(board, square)
    obj_pts = [obj] * len(views)
    img_pts = [c.reshape(-1, 1, 2) for _, c in views]
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    except cv2.error as e:
        raise VOError(f"calibrateCamera failed: {getattr(e, 'err', e)}") from None
    per_image: dict[Path, float] = {}
    for (f, c), rv, tv in zip(views, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, dist)
        per_image[f] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
    cam = PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                        size[0], size[1], tuple(float(v) for v in np.ravel(dist)))
    return CalibrationResult(cam, float(rms), [f for f, _ in views], skipped, per_image, board,
                             square)

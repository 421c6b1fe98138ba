"""The border-piece search (``border_extent``): a short piece of a bend's boundary leaving the
image at its side edge, and the slivers too short to give a direction."""

from __future__ import annotations

import cv2
import numpy as np

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config


def _corner_image(piece_len: float) -> np.ndarray:
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(70, 4, (480, 848, 3)), 0, 255).astype(np.uint8)
    cv2.line(img, (0, 420), (250, 330), (235, 235, 235), 9, cv2.LINE_AA)  # left boundary
    a = np.radians(68.0)  # the right piece: 68 degrees from the vertical, ends on the border
    x1, y1 = 847.0, 262.0
    x2, y2 = x1 - piece_len * np.sin(a), y1 - piece_len * np.cos(a)
    cv2.line(img, (int(round(x1 + 20 * np.sin(a))), int(round(y1 + 20 * np.cos(a)))),
             (int(round(x2)), int(round(y2))), (235, 235, 235), 5, cv2.LINE_AA)
    return img


def test_border_piece_found_and_on_the_border():
    img = _corner_image(40.0)
    cfg = load_config("kart", border_extent=0.2)
    b = LaneDetector(cfg).detect(img)
    assert b.right is not None, b.reason
    x1, y1, x2, y2 = b.right
    assert x1 >= 847 - 6 and abs(y1 - 262) <= 4
    assert 24 <= np.hypot(x2 - x1, y2 - y1) <= 45


def test_border_sliver_not_reported():
    cfg = load_config("kart", border_extent=0.2)
    b = LaneDetector(cfg).detect(_corner_image(14.0))
    assert b.right is None or b.right[1] > 300, b.reason  # no sliver at the corner

"""KLT point tracking (pyramidal Lucas-Kanade) with a forward-backward consistency check.

Each frame's grey image is prepared once (:meth:`KLTTracker.prepare`) and used twice: as the
"next" image when tracking into it and as the "previous" image for the following frame. (OpenCV
5's Python binding no longer accepts prebuilt pyramids, so LK builds them internally.)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.features import _to_gray


@dataclass(frozen=True)
class TrackResult:
    xy: np.ndarray      # N×2 tracked positions (undefined where ``ok`` is False)
    ok: np.ndarray      # N bool: tracked and passed the forward-backward check


class KLTTracker:
    def __init__(self, window: int = 21, levels: int = 3, fb_max_px: float = 1.0,
                 max_iter: int = 30, eps: float = 0.01) -> None:
        self.win = (int(window), int(window))
        self.levels = int(levels)
        self.fb_max = float(fb_max_px)
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iter, eps)

    def prepare(self, image: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(_to_gray(image))

    def track(self, prev_pyr: np.ndarray, next_pyr: np.ndarray,
              pts: np.ndarray, init: np.ndarray | None = None) -> TrackResult:
        """Track ``pts`` (N×2) from ``prev_pyr`` to ``next_pyr`` (images from :meth:`prepare`).

        ``init``: starting guesses in the next image (e.g. descriptor matches to refine).
        """
        pts = np.asarray(pts, dtype=np.float32).reshape(-1, 1, 2)
        n = len(pts)
        if n == 0:
            return TrackResult(np.zeros((0, 2)), np.zeros(0, dtype=bool))
        flags, guess = 0, None
        if init is not None:
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
            guess = np.asarray(init, dtype=np.float32).reshape(-1, 1, 2).copy()
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev_pyr, next_pyr, pts, guess, winSize=self.win,
                                              maxLevel=self.levels, criteria=self.criteria,
                                              flags=flags)
        if p1 is None:
            return TrackResult(np.zeros((n, 2)), np.zeros(n, dtype=bool))
        xy = p1.reshape(-1, 2).astype(np.float64)
        h, w = next_pyr.shape[:2]
        inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] <= h - 1)
        ok = (st1.ravel() == 1) & inside
        if self.fb_max > 0:
            p0r, st2, _ = cv2.calcOpticalFlowPyrLK(next_pyr, prev_pyr, p1, None,
                                                   winSize=self.win, maxLevel=self.levels,
                                                   criteria=self.criteria)
            fb = np.linalg.norm((p0r - pts).reshape(-1, 2), axis=1)
            ok &= (st2.ravel() == 1) & (fb < self.fb_max)
        return TrackResult(xy, ok)


def occupancy_mask(shape: tuple[int, int], pts: np.ndarray, radius: int) -> np.ndarray:
    """uint8 mask (255 = free) with discs of ``radius`` around ``pts`` cleared, for re-detection."""
    mask = np.full(shape[:2], 255, dtype=np.uint8)
    for x, y in np.asarray(pts).reshape(-1, 2).astype(int):
        cv2.circle(mask, (int(x), int(y)), radius, 0, -1)
    return mask

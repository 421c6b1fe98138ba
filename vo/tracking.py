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


def align_scaled(img0: np.ndarray, img1: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                 scale: np.ndarray, window: int = 11, iterations: int = 10,
                 min_zncc: float = 0.8, max_scale_change: float = 2.0) -> TrackResult:
    """Sub-pixel position in ``img1`` of the patch around each ``p0`` (N×2) of ``img0``,
    starting at ``p1`` with the patch's size ``scale`` times its size in ``img0``.

    Inverse-compositional Gauss-Newton over the translation and an isotropic scale, on
    gain/bias-normalised patches, so patches that grew or shrank (a longer step towards them)
    still align, where translation-only LK loses them. ``ok``: converged, correlation (ZNCC) at
    least ``min_zncc``, inside the image, scale within ``max_scale_change`` of its start.
    """
    p0 = np.asarray(p0, dtype=np.float64).reshape(-1, 2)
    n = len(p0)
    if n == 0:
        return TrackResult(np.zeros((0, 2)), np.zeros(0, dtype=bool))
    a = _as_float(img0)
    b = _as_float(img1)
    r = window // 2
    g = np.arange(-r - 1, r + 2, dtype=np.float64)            # with a 1-px border
    gx, gy = np.meshgrid(g, g)
    k = len(g)
    T = _sample(a, (p0[:, 0, None, None] + gx).reshape(n, -1),
                (p0[:, 1, None, None] + gy).reshape(n, -1)).reshape(n, k, k).astype(np.float64)
    tx = 0.5 * (T[:, 1:-1, 2:] - T[:, 1:-1, :-2])
    ty = 0.5 * (T[:, 2:, 1:-1] - T[:, :-2, 1:-1])
    tc = T[:, 1:-1, 1:-1].reshape(n, -1)
    tx, ty = tx.reshape(n, -1), ty.reshape(n, -1)
    ux, uy = gx[1:-1, 1:-1].ravel(), gy[1:-1, 1:-1].ravel()
    sd = tc.std(axis=1) + 1e-6
    tn = (tc - tc.mean(axis=1, keepdims=True)) / sd[:, None]
    tx, ty = tx / sd[:, None], ty / sd[:, None]
    J = np.stack((tx, ty, tx * ux + ty * uy), axis=2)          # N×M×3
    H = np.einsum("nmi,nmj->nij", J, J)
    det = np.linalg.det(H)
    good = det > 1e-9 * np.maximum(np.einsum("nii->n", H), 1e-12) ** 3
    H[~good] = np.eye(3)
    A = np.linalg.inv(H) @ J.transpose(0, 2, 1)              # N×3×M: the Gauss-Newton step
    p = np.asarray(p1, dtype=np.float64).reshape(-1, 2).copy()
    s0 = np.asarray(scale, dtype=np.float64).reshape(-1).copy()
    s = s0.copy()
    active = good.copy()
    conv = np.zeros(n, dtype=bool)
    e = np.zeros_like(tn)
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        X = p[idx, 0, None] + s[idx, None] * ux
        Y = p[idx, 1, None] + s[idx, None] * uy
        im = _sample(b, X, Y)
        im = (im - im.mean(axis=1, keepdims=True)) / (im.std(axis=1, keepdims=True) + 1e-6)
        e[idx] = im - tn[idx]
        d = (A[idx] @ e[idx][:, :, None])[:, :, 0]
        d[:, 2] = np.clip(d[:, 2], -0.5, 0.5)
        s_new = s[idx] / (1.0 + d[:, 2])
        p[idx] -= s_new[:, None] * d[:, :2]
        s[idx] = s_new
        done = np.linalg.norm(s_new[:, None] * d[:, :2], axis=1) < 0.02
        conv[idx[done]] = True
        active[idx[done]] = False
    # correlation at the final position (both patches have unit variance)
    X = p[:, 0, None] + s[:, None] * ux
    Y = p[:, 1, None] + s[:, None] * uy
    im = _sample(b, X, Y)
    im = (im - im.mean(axis=1, keepdims=True)) / (im.std(axis=1, keepdims=True) + 1e-6)
    zncc = np.mean(im * tn, axis=1)
    h, w = b.shape[:2]
    inside = (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] <= h - 1)
    ratio = s / np.maximum(s0, 1e-9)
    ok = (conv & good & inside & (zncc >= min_zncc) & (ratio < max_scale_change)
          & (ratio > 1.0 / max_scale_change))
    return TrackResult(p, ok)


def _as_float(img: np.ndarray) -> np.ndarray:
    return img if img.dtype == np.float32 else _to_gray(img).astype(np.float32)


def _sample(img: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Bilinear samples of the float32 image ``img`` at (X, Y) (N×M arrays, M < 32k)."""
    mx = X.astype(np.float32)
    my = Y.astype(np.float32)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

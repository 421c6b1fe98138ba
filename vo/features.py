"""Keypoints and descriptors (ORB, SIFT, RootSIFT), spread over the image by a per-cell budget.

Few, well-spread features beat many clustered ones for both accuracy and speed: the detector is
run once with a generous count, then :func:`grid_select` keeps the strongest few per grid cell
and descriptors are computed only for those.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.errors import VOError


@dataclass(frozen=True)
class Features:
    """``xy`` (N×2 float64 pixels in the full-size image), ``descriptors`` (N×D) or ``None``."""

    xy: np.ndarray
    descriptors: np.ndarray | None
    response: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)

    @property
    def binary(self) -> bool:
        return self.descriptors is not None and self.descriptors.dtype == np.uint8

    @staticmethod
    def empty(dim: int = 0, binary: bool = False) -> Features:
        d = np.zeros((0, dim), np.uint8 if binary else np.float32) if dim else None
        return Features(np.zeros((0, 2)), d, np.zeros(0))

    def subset(self, idx: np.ndarray) -> Features:
        d = None if self.descriptors is None else self.descriptors[idx]
        return Features(self.xy[idx], d, self.response[idx])


def grid_select(xy: np.ndarray, response: np.ndarray, size: tuple[int, int], n: int,
                rows: int, cols: int) -> np.ndarray:
    """Indices of at most ``n`` points, the strongest ``ceil(n / cells)`` of each grid cell first.

    Cells with fewer points leave their budget to the strongest remaining points anywhere, so
    ``n`` points are returned whenever there are that many. ``size`` is (width, height).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    m = len(xy)
    if m <= n:
        return np.arange(m)
    w, h = size
    cx = np.clip((xy[:, 0] * cols / max(w, 1)).astype(int), 0, cols - 1)
    cy = np.clip((xy[:, 1] * rows / max(h, 1)).astype(int), 0, rows - 1)
    cell = cy * cols + cx
    order = np.lexsort((-np.asarray(response, dtype=np.float64), cell))  # by cell, strongest first
    sorted_cell = cell[order]
    starts = np.searchsorted(sorted_cell, sorted_cell, side="left")
    rank = np.arange(m) - starts                                         # rank within its cell
    per_cell = int(np.ceil(n / (rows * cols)))
    first = order[rank < per_cell]
    if len(first) >= n:
        # more than n: keep the n with the lowest in-cell rank, ties by response
        r = rank[rank < per_cell]
        keep = np.lexsort((-response[first], r))[:n]
        return np.sort(first[keep])
    rest = order[rank >= per_cell]
    rest = rest[np.argsort(-response[rest], kind="stable")][: n - len(first)]
    return np.sort(np.concatenate((first, rest)))


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        return cv2.convertScaleAbs(image)
    return image


def rootsift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelović & Zisserman): L1-normalise, then element-wise square root."""
    d = desc.astype(np.float32)
    d /= d.sum(axis=1, keepdims=True) + 1e-7
    return np.sqrt(d)


class FeatureExtractor:
    """Detect, spread and describe features in one image.

    ``kind``: orb | sift | rootsift. ``scale`` < 1 detects on a resized image (coordinates are
    returned in the full-size image). ``describe=False`` skips descriptors (KLT seeding).
    """

    def __init__(self, kind: str = "sift", n_features: int = 1000, grid: tuple[int, int] = (4, 8),
                 scale: float = 1.0, fast_threshold: int = 12, orb_levels: int = 8) -> None:
        if kind not in ("orb", "sift", "rootsift"):
            raise VOError(f"unknown feature type {kind!r} (orb, sift, rootsift)")
        self.kind = kind
        self.n = int(n_features)
        self.grid = grid
        self.scale = float(scale)
        # Detect a pool ~2.5x the budget so each cell has candidates to choose from.
        pool = int(self.n * 2.5)
        if kind == "orb":
            self._det = cv2.ORB_create(nfeatures=pool, scaleFactor=1.2, nlevels=orb_levels,
                                       fastThreshold=fast_threshold)
            # KLT seeds: corners of the full-size image only (coarse-level corners are poorly
            # localised at full size, and LK needs no scale invariance)
            self._seed = cv2.ORB_create(nfeatures=pool, nlevels=1, fastThreshold=fast_threshold)
        else:
            self._det = cv2.SIFT_create(nfeatures=pool)
            self._seed = self._det

    @property
    def binary(self) -> bool:
        return self.kind == "orb"

    @property
    def dim(self) -> int:
        return 32 if self.kind == "orb" else 128

    def _prepare(self, image: np.ndarray) -> np.ndarray:
        g = _to_gray(image)
        if self.scale != 1.0:
            g = cv2.resize(g, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
        return g

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None,
               n: int | None = None) -> Features:
        """Spread keypoints without descriptors (for KLT). ``mask``: full-size, 0 = excluded."""
        g = self._prepare(image)
        m = None
        if mask is not None:
            m = mask if self.scale == 1.0 else cv2.resize(
                mask, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
        kps = self._seed.detect(g, m)
        kps, xy, resp = self._spread(kps, g.shape, self.n if n is None else n)
        return Features(xy, None, resp)

    def extract(self, image: np.ndarray) -> Features:
        """Spread keypoints with descriptors, each computed once."""
        g = self._prepare(image)
        if self.kind == "orb":
            kps = self._det.detect(g, None)
            kps, _, _ = self._spread(kps, g.shape, self.n)
            kps, desc = self._det.compute(g, kps)
        else:
            # SIFT: one pass (pyramid built once), then keep the spread subset.
            kps, desc = self._det.detectAndCompute(g, None)
            if desc is not None and len(kps):
                xy = np.array([k.pt for k in kps], dtype=np.float64)
                resp = np.array([k.response for k in kps])
                idx = grid_select(xy, resp, (g.shape[1], g.shape[0]), self.n, *self.grid)
                kps = [kps[i] for i in idx]
                desc = desc[idx]
        if desc is None or not kps:
            return Features.empty(self.dim, self.binary)
        xy = self._full_xy(np.array([k.pt for k in kps], dtype=np.float64))
        resp = np.array([k.response for k in kps], dtype=np.float64)
        if self.kind == "rootsift":
            desc = rootsift(desc)
        return Features(xy, desc, resp)

    def _spread(self, kps, shape, n):
        if not kps:
            return [], np.zeros((0, 2)), np.zeros(0)
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        resp = np.array([k.response for k in kps], dtype=np.float64)
        idx = grid_select(xy, resp, (shape[1], shape[0]), n, *self.grid)
        return [kps[i] for i in idx], self._full_xy(xy[idx]), resp[idx]

    def _full_xy(self, xy: np.ndarray) -> np.ndarray:
        if self.scale == 1.0:
            return xy
        return (xy + 0.5) / self.scale - 0.5

"""Descriptor correspondences: brute force or FLANN, Lowe's ratio test, optional mutual check.

BF uses Hamming distance for binary descriptors (ORB) and L2 for float ones (SIFT, RootSIFT);
FLANN uses LSH for binary and randomised KD-trees for float descriptors.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.errors import VOError

FLANN_INDEX_KDTREE = 1
FLANN_INDEX_LSH = 6


@dataclass(frozen=True)
class MatchResult:
    """``query_idx[i]`` matches ``train_idx[i]``; counts before/after ratio (and mutual) test."""

    query_idx: np.ndarray
    train_idx: np.ndarray
    distance: np.ndarray
    n_candidates: int      # query descriptors with a nearest neighbour (before the ratio test)
    n_after_ratio: int     # passing the ratio test (before the mutual check)

    def __len__(self) -> int:
        return len(self.query_idx)

    @staticmethod
    def empty() -> MatchResult:
        z = np.zeros(0, dtype=np.int64)
        return MatchResult(z, z.copy(), np.zeros(0), 0, 0)


def ratio_test(d1: np.ndarray, d2: np.ndarray, ratio: float) -> np.ndarray:
    """Mask of matches whose best distance is below ``ratio`` times the second best."""
    return np.asarray(d1) < ratio * np.asarray(d2)


def _l2_two_nearest(a: np.ndarray, b: np.ndarray, reverse: bool = False):
    """For each row of ``a``: nearest and second-nearest row of ``b`` (L2), and, with
    ``reverse``, the nearest row of ``a`` for each row of ``b``.

    ``|a|^2`` is constant along a row, so the search runs on ``|b|^2 - 2 a.b`` and square
    roots are taken only of the chosen entries.
    """
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    aa = (a * a).sum(axis=1)
    bb = (b * b).sum(axis=1)
    G = a @ b.T
    best_q = None
    if reverse:
        best_q = np.argmin(aa[:, None] - 2.0 * G, axis=0).astype(np.int64)
    G *= -2.0
    G += bb[None, :]
    rows = np.arange(len(a))
    i1 = np.argmin(G, axis=1)
    g1 = G[rows, i1].copy()
    G[rows, i1] = np.inf
    i2 = np.argmin(G, axis=1)
    g2 = G[rows, i2]
    d1 = np.sqrt(np.maximum(g1 + aa, 0.0)).astype(np.float64)
    d2 = np.sqrt(np.maximum(g2 + aa, 0.0)).astype(np.float64)
    return rows.astype(np.int64), i1.astype(np.int64), d1, d2, best_q


class DescriptorMatcher:
    """``method``: bf | flann; ``binary``: Hamming/LSH instead of L2/KD-tree."""

    def __init__(self, method: str = "bf", binary: bool = False, ratio: float = 0.7,
                 mutual: bool = False) -> None:
        if method not in ("bf", "flann"):
            raise VOError(f"unknown descriptor matcher {method!r} (bf, flann)")
        if not 0.0 < ratio <= 1.0:
            raise VOError(f"ratio must be in (0, 1], got {ratio}")
        self.method = method
        self.binary = binary
        self.ratio = float(ratio)
        self.mutual = bool(mutual)
        if method == "bf":
            self._m = cv2.BFMatcher(cv2.NORM_HAMMING if binary else cv2.NORM_L2)
        elif binary:
            self._m = cv2.FlannBasedMatcher(
                dict(algorithm=FLANN_INDEX_LSH, table_number=6, key_size=12, multi_probe_level=1),
                dict(checks=32))
        else:
            self._m = cv2.FlannBasedMatcher(dict(algorithm=FLANN_INDEX_KDTREE, trees=4),
                                            dict(checks=32))

    def match(self, query: np.ndarray | None, train: np.ndarray | None) -> MatchResult:
        if query is None or train is None or len(query) < 1 or len(train) < 2:
            return MatchResult.empty()
        if self.method == "flann" and not self.binary:
            query = np.ascontiguousarray(query, dtype=np.float32)
            train = np.ascontiguousarray(train, dtype=np.float32)
        best_q = None
        if self.method == "bf" and not self.binary:
            # exhaustive L2 as one matrix product (same matches as cv2.BFMatcher, faster here)
            q_a, t_a, d1_a, d2_a, best_q = _l2_two_nearest(query, train, self.mutual)
        else:
            if self.method == "flann":
                # FLANN's randomised trees / hash tables draw from OpenCV's (per-thread) RNG:
                # seeded per call, a run gives the same matches every time
                cv2.setRNGSeed(0x6B617274)
            knn = self._m.knnMatch(query, train, k=2)
            q, t, d1, d2 = [], [], [], []
            for pair in knn:
                if len(pair) == 0:
                    continue
                q.append(pair[0].queryIdx)
                t.append(pair[0].trainIdx)
                d1.append(pair[0].distance)
                d2.append(pair[1].distance if len(pair) > 1 else np.inf)
            if not q:
                return MatchResult.empty()
            q_a, t_a = np.array(q, dtype=np.int64), np.array(t, dtype=np.int64)
            d1_a, d2_a = np.array(d1, dtype=np.float64), np.array(d2, dtype=np.float64)
        n_cand = len(q_a)
        keep = ratio_test(d1_a, d2_a, self.ratio)
        n_ratio = int(keep.sum())
        q_a, t_a, d1_a = q_a[keep], t_a[keep], d1_a[keep]
        if self.mutual and len(q_a):
            if best_q is None:
                back = self._m.match(train, query)
                best_q = np.full(len(train), -1, dtype=np.int64)
                for m in back:
                    best_q[m.queryIdx] = m.trainIdx
            ok = best_q[t_a] == q_a
            q_a, t_a, d1_a = q_a[ok], t_a[ok], d1_a[ok]
        # one query per train descriptor: keep the closest where several chose the same one
        if len(t_a):
            order = np.lexsort((d1_a, t_a))
            first = np.ones(len(order), dtype=bool)
            first[1:] = t_a[order][1:] != t_a[order][:-1]
            sel = np.sort(order[first])
            q_a, t_a, d1_a = q_a[sel], t_a[sel], d1_a[sel]
        return MatchResult(q_a, t_a, d1_a, n_cand, n_ratio)

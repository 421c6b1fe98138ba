"""Guided matching: map points projected with a pose estimate, matched to nearby features.

After PnP on the keyframe's matches, the points of the last few keyframes are projected into
the frame and each takes the closest-in-appearance unmatched feature within a small radius
(no ratio test against the whole image, so repeated texture far away cannot interfere).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vo.pose import project


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise descriptor distance: Hamming for uint8 (binary), L2 otherwise."""
    if a.dtype == np.uint8:
        return np.unpackbits(a ^ b, axis=1).sum(axis=1).astype(np.float64)
    return np.linalg.norm(a.astype(np.float32) - b.astype(np.float32), axis=1)


def match_by_projection(T_cw: np.ndarray, X: np.ndarray, point_desc: np.ndarray,
                        feat_xy: np.ndarray, feat_desc: np.ndarray, K: np.ndarray,
                        size: tuple[int, int], radius: float, max_dist: float,
                        second_ratio: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """(feature index, point index) pairs for points ``X`` (world) seen by camera ``T_cw``.

    A point takes the better of the two features nearest to its projection (within ``radius``
    px) if its descriptor distance is at most ``max_dist`` and below ``second_ratio`` times the
    other's; each feature keeps only its closest point.
    """
    none = np.zeros(0, dtype=np.int64)
    if len(X) == 0 or len(feat_xy) == 0:
        return none, none.copy()
    uv, z = project(T_cw, X, K)
    w, h = size
    vis = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < w)
                         & (uv[:, 1] < h))
    if len(vis) == 0:
        return none, none.copy()
    k = min(2, len(feat_xy))
    dd, jj = cKDTree(feat_xy).query(uv[vis], k=k, distance_upper_bound=radius)
    dd, jj = dd.reshape(len(vis), k), jj.reshape(len(vis), k)
    hit = np.isfinite(dd[:, 0])
    vis, dd, jj = vis[hit], dd[hit], jj[hit]
    if len(vis) == 0:
        return none, none.copy()
    dist = np.full((len(vis), k), np.inf)
    for c in range(k):
        valid = np.isfinite(dd[:, c])
        dist[valid, c] = descriptor_distance(feat_desc[jj[valid, c]], point_desc[vis[valid]])
    rows = np.arange(len(vis))
    best = np.argmin(dist, axis=1)
    d1 = dist[rows, best]
    d2 = dist[rows, 1 - best] if k == 2 else np.full(len(vis), np.inf)
    accept = (d1 <= max_dist) & (d1 < second_ratio * d2)
    feat = jj[rows, best][accept]
    pt = vis[accept]
    order = np.argsort(d1[accept], kind="stable")
    _, first = np.unique(feat[order], return_index=True)
    return feat[order][first].astype(np.int64), pt[order][first].astype(np.int64)

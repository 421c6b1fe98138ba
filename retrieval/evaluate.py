"""Retrieval figures against ground truth: recall@k within a radius (metres) or a viewing-angle
threshold, over the ranked map rows of each query."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def recall_at(hits: np.ndarray, ranked: Sequence[Sequence[int]], ks: Sequence[int] = (1, 5)
              ) -> dict[int, float]:
    """``hits[q, m]``: map row m is a correct answer for query q; ``ranked[q]``: map rows, best
    first. Recall@k = share of queries with a correct row among their first k."""
    out = {}
    for k in ks:
        ok = [bool(np.any(hits[q, list(r)[:k]])) if len(r) else False
              for q, r in enumerate(ranked)]
        out[int(k)] = float(np.mean(ok)) if ok else float("nan")
    return out


def position_hits(query_pos: np.ndarray, map_pos: np.ndarray, radius: float) -> np.ndarray:
    """Map frames within ``radius`` metres of each query's true position (Q x M bool)."""
    d = np.linalg.norm(np.asarray(query_pos)[:, None, :] - np.asarray(map_pos)[None], axis=2)
    return d <= radius


def view_hits(query_R: np.ndarray, map_R: np.ndarray, max_deg: float) -> np.ndarray:
    """Map frames whose optical axis is within ``max_deg`` of the query's (Q x M bool)."""
    zq, zm = np.asarray(query_R)[:, :, 2], np.asarray(map_R)[:, :, 2]
    return np.degrees(np.arccos(np.clip(zq @ zm.T, -1.0, 1.0))) <= max_deg

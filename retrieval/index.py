"""Nearest-neighbour index over the map's (reduced) vectors: exact numpy, scikit-learn BallTree
or faiss (optional extra, imported lazily). Always rebuilt from the stored vectors, so nothing
but arrays is ever saved. Which one is the default: bench/retrieval_bench.py."""

from __future__ import annotations

import numpy as np

from retrieval import RetrievalError
from retrieval.config import INDEX_KINDS


class VectorIndex:
    """Top-k Euclidean search. ``query(Q, k)`` returns (distances, indices), each len(Q)×k,
    nearest first (k is capped at the map size)."""

    def __init__(self, vectors: np.ndarray, kind: str = "exact") -> None:
        X = np.ascontiguousarray(np.asarray(vectors, dtype=np.float32))
        if X.ndim != 2 or len(X) == 0:
            raise RetrievalError("an index needs at least one vector")
        if kind not in INDEX_KINDS:
            raise RetrievalError(f"unknown index {kind!r} ({', '.join(INDEX_KINDS)})")
        self.kind = kind
        self.vectors = X
        self._sq = (X.astype(np.float64) ** 2).sum(1)
        if kind == "balltree":
            from sklearn.neighbors import BallTree

            self._tree = BallTree(X, leaf_size=40)
        elif kind == "faiss":
            try:
                import faiss
            except ImportError as e:  # pragma: no cover - depends on the optional extra
                raise RetrievalError("index 'faiss' needs the faiss-cpu package "
                                     "(pip install faiss-cpu)") from e
            self._faiss = faiss.IndexFlatL2(X.shape[1])
            self._faiss.add(X)

    def __len__(self) -> int:
        return len(self.vectors)

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    def query(self, Q: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        Q = np.atleast_2d(np.asarray(Q, dtype=np.float32))
        if Q.shape[1] != self.dim:
            raise RetrievalError(f"query vectors of dimension {Q.shape[1]} do not fit an index "
                                 f"of dimension {self.dim}")
        k = max(1, min(int(k), len(self)))
        if self.kind == "balltree":
            d, i = self._tree.query(Q, k=k)
            return d.astype(np.float64), i.astype(np.int64)
        if self.kind == "faiss":
            d2, i = self._faiss.search(np.ascontiguousarray(Q), k)
            return np.sqrt(np.maximum(d2, 0)).astype(np.float64), i.astype(np.int64)
        d2 = self._sq[None, :] - 2.0 * (Q @ self.vectors.T) + (Q.astype(np.float64) ** 2
                                                               ).sum(1)[:, None]
        if k < len(self):
            i = np.argpartition(d2, k - 1, axis=1)[:, :k]
        else:
            i = np.tile(np.arange(len(self)), (len(Q), 1))
        dd = np.take_along_axis(d2, i, axis=1)
        o = np.argsort(dd, axis=1, kind="stable")
        i = np.take_along_axis(i, o, axis=1)
        dd = np.take_along_axis(dd, o, axis=1)
        return np.sqrt(np.maximum(dd, 0)), i.astype(np.int64)

"""Visual vocabulary: k-means centres over local descriptors, stored as plain arrays."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from retrieval import RetrievalError


@dataclass(frozen=True)
class Vocabulary:
    """``centres``: K×D float32 word centres."""

    centres: np.ndarray

    @property
    def size(self) -> int:
        return int(self.centres.shape[0])

    @property
    def dim(self) -> int:
        return int(self.centres.shape[1])

    def assign(self, desc: np.ndarray) -> np.ndarray:
        """Index of the nearest word of each descriptor (N,)."""
        d = np.asarray(desc, dtype=np.float32)
        if d.ndim != 2 or d.shape[1] != self.dim:
            raise RetrievalError(f"descriptors of dimension {d.shape[-1] if d.ndim else 0} "
                                 f"do not fit a {self.dim}-D vocabulary")
        if len(d) == 0:
            return np.zeros(0, dtype=np.int64)
        c = self.centres
        d2 = (d * d).sum(1)[:, None] - 2.0 * d @ c.T + (c * c).sum(1)[None, :]
        return np.argmin(d2, axis=1)


def sample_descriptors(descs: Sequence[np.ndarray], per_image: int, seed: int = 0,
                       max_total: int = 50_000) -> np.ndarray:
    """At most ``per_image`` descriptors of each image, drawn without replacement, at most
    ``max_total`` in all (0 = no cap)."""
    rng = np.random.default_rng(seed)
    out = []
    for d in descs:
        d = np.asarray(d, dtype=np.float32)
        if len(d) > per_image:
            d = d[rng.choice(len(d), per_image, replace=False)]
        out.append(d)
    if not out:
        raise RetrievalError("no descriptors to train a vocabulary from")
    X = np.concatenate(out, axis=0)
    if max_total and len(X) > max_total:
        # big maps: a uniform subsample keeps the k-means cost bounded (64 words need far
        # fewer than 50 000 samples)
        X = X[np.sort(rng.choice(len(X), max_total, replace=False))]
    return X


def _sq_dists(X: np.ndarray, C: np.ndarray) -> np.ndarray:
    return np.maximum((X * X).sum(1)[:, None] - 2.0 * X @ C.T + (C * C).sum(1)[None, :], 0)


def kmeans(X: np.ndarray, k: int, seed: int = 0, iters: int = 50, tol: float = 1e-4,
           n_init: int = 3) -> np.ndarray:
    """Best (lowest inertia) of ``n_init`` runs of :func:`kmeans_once`."""
    best, best_in = None, np.inf
    for i in range(n_init):
        C, inertia = kmeans_once(X, k, seed + 7919 * i, iters, tol)
        if inertia < best_in:
            best, best_in = C, inertia
    return best


def kmeans_once(X: np.ndarray, k: int, seed: int = 0, iters: int = 50, tol: float = 1e-4
                ) -> tuple[np.ndarray, float]:
    """Lloyd's k-means with k-means++ seeding (Arthur & Vassilvitskii 2007) in numpy.

    scikit-learn's KMeans took 49 s for 22 500 x 128 descriptors and 64 words on this shared
    2-core machine (its thread pool fights the other processes); this takes well under 1 s."""
    rng = np.random.default_rng(seed)
    X = np.asarray(X, dtype=np.float32)
    C = np.empty((k, X.shape[1]), dtype=np.float32)
    C[0] = X[rng.integers(len(X))]
    d2 = _sq_dists(X, C[:1])[:, 0]
    for j in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        C[j] = X[rng.choice(len(X), p=p)]
        d2 = np.minimum(d2, _sq_dists(X, C[j:j + 1])[:, 0])
    prev = np.inf
    for _ in range(iters):
        D = _sq_dists(X, C)
        a = np.argmin(D, axis=1)
        inertia = float(D[np.arange(len(X)), a].sum())
        onehot = np.zeros((len(X), k), dtype=np.float32)
        onehot[np.arange(len(X)), a] = 1.0
        cnt = onehot.sum(0)
        S = onehot.T @ X
        live = cnt > 0
        C[live] = S[live] / cnt[live, None]
        if (~live).any():  # empty word: restart it at the worst-fitted descriptors
            far = np.argsort(-D[np.arange(len(X)), a])[: int((~live).sum())]
            C[~live] = X[far]
        if prev - inertia <= tol * max(prev, 1e-12):
            break
        prev = inertia
    D = _sq_dists(X, C)
    return C, float(D.min(axis=1).sum())


def train_vocabulary(desc: np.ndarray, k: int = 64, seed: int = 0,
                     minibatch_above: int = 200_000) -> Vocabulary:
    """k-means of the descriptors; scikit-learn's mini-batch k-means above ``minibatch_above``
    descriptors (city-size maps), numpy Lloyd iterations below."""
    X = np.asarray(desc, dtype=np.float32)
    if X.ndim != 2 or len(X) < k:
        raise RetrievalError(f"need at least {k} descriptors to train {k} words, got "
                             f"{len(X) if X.ndim == 2 else 0}")
    if len(X) > minibatch_above:
        from sklearn.cluster import MiniBatchKMeans

        km = MiniBatchKMeans(n_clusters=k, random_state=seed, batch_size=4096, n_init=3,
                             max_iter=100)
        km.fit(X)
        return Vocabulary(km.cluster_centers_.astype(np.float32))
    return Vocabulary(kmeans(X, k, seed))


def train_vocabularies(desc: np.ndarray, k: int = 64, n: int = 1, seed: int = 0
                       ) -> tuple[Vocabulary, ...]:
    """``n`` vocabularies from different k-means seeds (and descriptor subsets when n > 1)."""
    X = np.asarray(desc, dtype=np.float32)
    out = []
    rng = np.random.default_rng(seed)
    for i in range(n):
        sub = X if n == 1 else X[rng.permutation(len(X))[: max(k * 50, len(X) * 3 // 4)]]
        out.append(train_vocabulary(sub, k, seed + 1000 * i))
    return tuple(out)

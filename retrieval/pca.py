"""PCA(-whitening) learned on the map's VLAD vectors, then L2 (Jegou & Chum 2012)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from retrieval import RetrievalError


@dataclass(frozen=True)
class PCAWhitening:
    """``mean`` (D,), ``components`` (d×D, rows orthonormal), ``scale`` (d,) applied after the
    projection (1/sqrt(eigenvalue) when whitening, ones otherwise)."""

    mean: np.ndarray
    components: np.ndarray
    scale: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.components.shape[0])

    def transform(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=np.float32))
        if X.shape[1] != self.mean.shape[0]:
            raise RetrievalError(f"vectors of dimension {X.shape[1]} do not fit a PCA learned "
                                 f"on {self.mean.shape[0]}")
        Y = ((X - self.mean) @ self.components.T) * self.scale
        n = np.linalg.norm(Y, axis=1, keepdims=True)
        return (Y / np.maximum(n, 1e-12)).astype(np.float32)


def fit_pca(X: np.ndarray, dim: int, whiten: bool = True, eps_rel: float = 1e-3,
            max_exact: int = 3000) -> PCAWhitening:
    """Principal directions of ``X`` (N×D). ``dim`` is capped at N-1 (a map of N images spans at
    most N-1 directions); whitening divides by sqrt(eigenvalue + eps_rel · largest)."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or len(X) < 3:
        raise RetrievalError(f"need at least 3 vectors to learn a PCA, got {len(X)}")
    d = max(1, min(int(dim), len(X) - 1, X.shape[1]))
    mean = X.mean(axis=0)
    if len(X) <= max_exact:
        # exact SVD of the centred data (N << D for maps of a few thousand images)
        _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
        ev = s[:d] ** 2 / max(len(X) - 1, 1)
        vt = vt[:d]
    else:
        # large maps: randomized SVD (Halko et al. 2011) of the centred data
        from sklearn.utils.extmath import randomized_svd

        _, s, vt = randomized_svd(X - mean, d, n_iter=4, random_state=0)
        ev = s ** 2 / max(len(X) - 1, 1)
    scale = 1.0 / np.sqrt(ev + eps_rel * ev[0]) if whiten else np.ones(d)
    return PCAWhitening(mean.astype(np.float32), vt.astype(np.float32),
                        scale.astype(np.float32))

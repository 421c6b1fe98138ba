"""VLAD: per-word residual sums, intra-normalisation, signed square root, L2 ("All about VLAD",
Arandjelovic & Zisserman 2013); several vocabularies are concatenated."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from retrieval.vocabulary import Vocabulary


def vlad(desc: np.ndarray, vocab: Vocabulary, intra: bool = True, power: bool = True
         ) -> np.ndarray:
    """One image's VLAD vector (K·D float32, unit L2 norm; zeros for no descriptors)."""
    K, D = vocab.size, vocab.dim
    d = np.asarray(desc, dtype=np.float32).reshape(-1, D)
    v = np.zeros((K, D), dtype=np.float32)
    if len(d):
        a = vocab.assign(d)
        # residual sums per word: sum of the descriptors minus count x centre (one product)
        onehot = np.zeros((len(d), K), dtype=np.float32)
        onehot[np.arange(len(d)), a] = 1.0
        v = onehot.T @ d - onehot.sum(0)[:, None] * vocab.centres
    if intra:
        n = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.divide(v, n, out=np.zeros_like(v), where=n > 0)
    v = v.ravel()
    if power:
        v = np.sign(v) * np.sqrt(np.abs(v))
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def multi_vlad(desc: np.ndarray, vocabs: Sequence[Vocabulary], intra: bool = True,
               power: bool = True) -> np.ndarray:
    """VLADs over several vocabularies, concatenated and L2-normalised again."""
    if len(vocabs) == 1:
        return vlad(desc, vocabs[0], intra, power)
    v = np.concatenate([vlad(desc, w, intra, power) for w in vocabs])
    return v / max(float(np.linalg.norm(v)), 1e-12)

"""Vocabularies + optional PCA-whitening as one encoder: descriptors -> global vector."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from retrieval import RetrievalError
from retrieval.config import RetrievalConfig
from retrieval.pca import PCAWhitening, fit_pca
from retrieval.threads import single_blas
from retrieval.vlad import multi_vlad
from retrieval.vocabulary import Vocabulary, sample_descriptors, train_vocabularies


@dataclass(frozen=True)
class VladEncoder:
    vocabs: tuple[Vocabulary, ...]
    pca: PCAWhitening | None = None

    @property
    def raw_dim(self) -> int:
        return sum(v.size * v.dim for v in self.vocabs)

    @property
    def dim(self) -> int:
        return self.pca.dim if self.pca is not None else self.raw_dim

    @property
    def desc_dim(self) -> int:
        return self.vocabs[0].dim

    def raw(self, desc: np.ndarray) -> np.ndarray:
        """The (multi-)VLAD before the PCA."""
        return multi_vlad(desc, self.vocabs)

    def encode(self, desc: np.ndarray) -> np.ndarray:
        v = self.raw(desc)
        return v if self.pca is None else self.pca.transform(v)[0]

    def encode_many(self, descs: Sequence[np.ndarray]) -> np.ndarray:
        with single_blas():
            V = np.array([self.raw(d) for d in descs], dtype=np.float32).reshape(
                len(descs), self.raw_dim)
            return V if self.pca is None else self.pca.transform(V)

    def reduce(self, V: np.ndarray) -> np.ndarray:
        """Raw VLADs (N x raw_dim) -> the encoder's output vectors."""
        return np.asarray(V, np.float32) if self.pca is None else self.pca.transform(V)

    @staticmethod
    def train_vocabs(descs: Sequence[np.ndarray], cfg: RetrievalConfig
                     ) -> tuple[Vocabulary, ...]:
        if not descs:
            raise RetrievalError("no map images to train a vocabulary from")
        with single_blas():
            X = sample_descriptors(descs, cfg.train_per_image, cfg.seed)
            return train_vocabularies(X, cfg.vocab_size, cfg.n_vocabs, cfg.seed)

    @staticmethod
    def train(descs: Sequence[np.ndarray], cfg: RetrievalConfig | None = None) -> VladEncoder:
        """Vocabularies from the (map) descriptors, then the PCA over their VLADs."""
        cfg = cfg or RetrievalConfig()
        enc = VladEncoder(VladEncoder.train_vocabs(descs, cfg))
        if cfg.pca_dim <= 0:
            return enc
        V = enc.encode_many(descs)
        return enc.with_pca(V, cfg)

    def with_pca(self, V_raw: np.ndarray, cfg: RetrievalConfig) -> VladEncoder:
        if cfg.pca_dim <= 0:
            return VladEncoder(self.vocabs)
        with single_blas():
            return VladEncoder(self.vocabs, fit_pca(V_raw, cfg.pca_dim, cfg.whiten))

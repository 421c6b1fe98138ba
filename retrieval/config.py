"""Settings of the retrieval layer (one dataclass, defaults with their source)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from retrieval import RetrievalError

INDEX_KINDS = ("exact", "balltree", "faiss")


@dataclass(frozen=True)
class RetrievalConfig:
    # features: RootSIFT (Arandjelovic & Zisserman 2012, "Three things everyone should know");
    # 1000 per image is the seed study's count
    features: str = "rootsift"
    n_features: int = 1000
    # 64 visual words: the seed study's vocabulary (design card: "64 VLAD words")
    vocab_size: int = 64
    # several vocabularies trained from different seeds, VLADs concatenated before the PCA
    # (Jegou & Chum 2012, "Negative evidences and co-occurrences"); measured on TUM fr1/rpy in
    # tests/retrieval/test_tum_recall.py
    n_vocabs: int = 1
    # descriptors sampled per image to train the k-means (all of them for small maps)
    train_per_image: int = 300
    # PCA-whitening to this many dimensions (Jegou & Chum 2012); 0 = none. The issue's --pca 256
    pca_dim: int = 256
    whiten: bool = True
    # index: chosen by bench/retrieval_bench.py (exact numpy on the PCA-reduced vectors)
    index: str = "exact"
    # geometric verification of the top candidates: ratio 0.7 (thesis / Lowe), at least 20
    # essential-matrix inliers (the VO's 30 relaxed: map and query views differ more)
    verify_top: int = 10
    # order of the verified candidates: "inliers" (most essential-matrix inliers first),
    # "view" (smallest relative rotation of the viewing direction first, from the verified
    # relative pose): on TUM fr1/rpy, top-20 re-ranked, recall@1 0.77-0.81 by inliers,
    # 0.95-0.97 by view (tests/retrieval/test_tum_recall.py); "position" (the verified frames
    # nearest to the query's position from their intersected rays, else least parallax first):
    # rendered circuit zigzag lap 2, recall@1 within 2 m 0.894 by inliers, 1.000 by position
    # on every 5th frame (tests/mapping/test_geomap_rendered.py)
    rerank: str = "position"
    ratio: float = 0.7
    min_inliers: int = 20
    ransac_px: float = 1.5
    seed: int = 0

    def replace(self, **kw: object) -> RetrievalConfig:
        kw = {k: v for k, v in kw.items() if v is not None}
        return dataclasses.replace(self, **kw).validated()

    def validated(self) -> RetrievalConfig:
        if self.features not in ("sift", "rootsift"):
            raise RetrievalError(f"features must be sift or rootsift, got {self.features!r}")
        if not 2 <= self.vocab_size <= 4096:
            raise RetrievalError(f"vocabulary size must be in 2..4096, got {self.vocab_size}")
        if not 1 <= self.n_vocabs <= 8:
            raise RetrievalError(f"number of vocabularies must be in 1..8, got {self.n_vocabs}")
        if self.pca_dim < 0:
            raise RetrievalError(f"PCA dimension must be >= 0, got {self.pca_dim}")
        if self.index not in INDEX_KINDS:
            raise RetrievalError(f"index must be one of {', '.join(INDEX_KINDS)}, got "
                                 f"{self.index!r}")
        if not 0.5 <= self.ratio <= 0.95:
            raise RetrievalError(f"ratio must be in 0.5..0.95, got {self.ratio}")
        if self.rerank not in ("inliers", "view", "position"):
            raise RetrievalError(f"rerank must be inliers, view or position, got "
                                 f"{self.rerank!r}")
        if self.verify_top < 0:
            raise RetrievalError(f"verify_top must be >= 0, got {self.verify_top}")
        if self.n_features < 50:
            raise RetrievalError(f"at least 50 features per image, got {self.n_features}")
        return self

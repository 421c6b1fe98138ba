"""Real data, issue 10's hard bar: TUM fr1/rpy, map = frames 0-74, queries = 75-149 (the
camera barely translates and rotates by up to 100 deg); a hit is a map frame whose ground-truth
optical axis is within 15 deg of the query's. A map frame within 15 deg exists for 0.973.

Measured (vocabulary trained on the map frames only; 64 words, 1000 features; ranges over
vocabulary seeds 0, 1, 2; /tmp scripts of the issue-10 session, the same functions as below):
- seed recipe (SIFT, VLAD L2 only, no PCA, no verification): recall@1 0.507, @5 0.747
- RootSIFT + intra-normalisation + power norm + PCA-whitening 64, no verification:
  @1 0.547-0.573, @5 0.760-0.827 (3 vocabularies or 2000 features: no clear gain)
- + top-20 re-ranked by essential-matrix inliers: @1 0.773-0.813, @5 0.893-0.933
- + top-10 re-ranked by the verified relative pose, smallest change of the viewing direction
  first (rerank="view"): @1 0.907-0.933
- + top-20, rerank="view": @1 0.947 / 0.947 / 0.973, @5 0.960 / 0.973 / 0.973 (PCA 256
  instead of 64: identical @1). The VLAD ranking has a hit in its top 20 for 0.96 of the
  queries; under near-pure rotation the inlier count does not order the views by direction,
  the verified relative rotation does.
"""

from __future__ import annotations

import pytest

from retrieval.config import RetrievalConfig
from tests.conftest import dataset
from tests.retrieval.tum_protocol import tum_features, tum_recall


@pytest.mark.slow
def test_tum_fr1_rpy_recall() -> None:
    src, xy, desc = tum_features(dataset("tum_fr1_rpy_vo"))
    cfg = RetrievalConfig(rerank="view", verify_top=20, pca_dim=64, min_inliers=15, seed=0)
    r = tum_recall(src, xy, desc, cfg)
    print(r)
    assert r["exists"] == pytest.approx(0.973, abs=0.001)   # the protocol of the issue
    # measured 0.947-0.973 over three vocabulary seeds; the bar is 0.85
    assert r["recall@1"] >= 0.85
    # measured 0.960-0.973
    assert r["recall@5"] >= 0.92

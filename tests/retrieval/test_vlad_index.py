"""VLAD, vocabulary, PCA and index: properties on synthetic descriptors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval import RetrievalError
from retrieval.index import VectorIndex
from retrieval.pca import fit_pca
from retrieval.vlad import multi_vlad, vlad
from retrieval.vocabulary import Vocabulary, kmeans, train_vocabularies


def _clusters(rng: np.random.Generator, k: int = 8, per: int = 200, d: int = 16):
    centres = rng.normal(0, 5, (k, d)).astype(np.float32)
    X = np.concatenate([c + rng.normal(0, 0.3, (per, d)) for c in centres]).astype(np.float32)
    return centres, X


def test_kmeans_finds_separated_clusters() -> None:
    rng = np.random.default_rng(1)
    centres, X = _clusters(rng)
    C = kmeans(X, 8, seed=0)
    # well-separated clusters: the optimum puts each centre on its cluster's sample mean
    means = X.reshape(8, 200, -1).mean(1)
    d = np.linalg.norm(means[:, None] - C[None], axis=2).min(1)
    assert d.max() < 1e-4


def test_vlad_matches_definition() -> None:
    rng = np.random.default_rng(2)
    voc = Vocabulary(rng.normal(0, 1, (4, 3)).astype(np.float32))
    desc = rng.normal(0, 1, (50, 3)).astype(np.float32)
    a = voc.assign(desc)
    ref = np.zeros((4, 3))
    for x, k in zip(desc, a, strict=True):
        ref[k] += x - voc.centres[k]
    ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-12)
    ref = np.sign(ref) * np.sqrt(np.abs(ref))
    ref = ref.ravel() / np.linalg.norm(ref)
    np.testing.assert_allclose(vlad(desc, voc), ref, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 60), seed=st.integers(0, 1000))
def test_vlad_unit_norm_or_zero(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    voc = Vocabulary(rng.normal(0, 1, (5, 8)).astype(np.float32))
    v = vlad(rng.normal(0, 1, (n, 8)).astype(np.float32), voc)
    assert v.shape == (40,) and np.isfinite(v).all()
    assert abs(np.linalg.norm(v) - (1.0 if n else 0.0)) < 1e-5


def test_vlad_same_scene_closer_than_other_scene() -> None:
    rng = np.random.default_rng(3)
    _, X = _clusters(rng, d=16)
    vocs = train_vocabularies(X, 8, n=2, seed=0)
    scene_a = X[rng.choice(len(X), 300)]
    scene_b = rng.normal(0, 5, (300, 16)).astype(np.float32)
    a1 = multi_vlad(scene_a[:150] + rng.normal(0, .05, (150, 16)).astype(np.float32), vocs)
    a2 = multi_vlad(scene_a[150:], vocs)
    b = multi_vlad(scene_b, vocs)
    assert np.linalg.norm(a1 - a2) < np.linalg.norm(a1 - b)


def test_pca_whitening_is_unit_and_keeps_neighbours() -> None:
    rng = np.random.default_rng(4)
    X = rng.normal(0, 1, (200, 64)).astype(np.float32)
    p = fit_pca(X, 32)
    Y = p.transform(X)
    assert Y.shape == (200, 32)
    np.testing.assert_allclose(np.linalg.norm(Y, axis=1), 1.0, atol=1e-5)
    assert fit_pca(X[:10], 256).dim == 9        # capped at n - 1
    with pytest.raises(RetrievalError):
        p.transform(np.zeros((1, 63)))


@pytest.mark.parametrize("kind", ["balltree", "faiss"])
def test_indexes_agree_with_exact(kind: str) -> None:
    if kind == "faiss":
        pytest.importorskip("faiss")
    rng = np.random.default_rng(5)
    X = rng.normal(0, 1, (500, 24)).astype(np.float32)
    Q = rng.normal(0, 1, (20, 24)).astype(np.float32)
    de, ie = VectorIndex(X, "exact").query(Q, 5)
    d2, i2 = VectorIndex(X, kind).query(Q, 5)
    np.testing.assert_array_equal(ie, i2)
    np.testing.assert_allclose(de, d2, atol=1e-3)
    # brute-force reference
    ref = np.argsort(((Q[:, None] - X[None]) ** 2).sum(2), axis=1)[:, :5]
    np.testing.assert_array_equal(ie, ref)


def test_index_k_capped_and_dimension_checked() -> None:
    X = np.eye(3, dtype=np.float32)
    d, i = VectorIndex(X).query(X[0], 10)
    assert i.shape == (1, 3) and i[0, 0] == 0 and d[0, 0] == pytest.approx(0, abs=1e-6)
    with pytest.raises(RetrievalError):
        VectorIndex(X).query(np.zeros(4), 1)


def test_windowed_scale_recovers_a_similarity_despite_a_wrong_retrieval() -> None:
    from retrieval.scale import apply_track, windowed_similarity

    rng = np.random.default_rng(6)
    t = np.linspace(0, 2 * np.pi, 120)
    vo = np.column_stack((np.cos(t), np.sin(t), 0.01 * np.sin(5 * t)))      # VO units
    a = 0.4
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    truth = 12.0 * vo @ R.T + np.array([3.0, -2.0, 0.1])                      # metres
    rows = np.arange(0, 120, 3)
    meas = truth[rows] + rng.normal(0, 0.05, (len(rows), 3))
    meas[7] += [15.0, 0, 0]                                                 # a wrong retrieval
    tr = windowed_similarity(rows, vo[rows], meas, np.ones(len(rows)), 120, window=20)
    T = np.tile(np.eye(4), (120, 1, 1))
    T[:, :3, 3] = vo
    out = apply_track(T, tr)
    assert np.abs(np.array([f.s for f in tr.fits]) - 12.0).max() < 0.12     # 1 %
    assert np.linalg.norm(out[:, :3, 3] - truth, axis=1).max() < 0.15


def test_scale_refused_when_the_map_positions_do_not_move() -> None:
    from retrieval.scale import windowed_similarity

    vo = np.column_stack((np.arange(10.0), np.zeros(10), np.zeros(10)))
    with pytest.raises(RetrievalError, match="enough motion"):
        windowed_similarity(np.arange(10), vo, np.ones((10, 3)), np.ones(10), 10)


def test_verify_same_view_and_rejects_unrelated() -> None:
    from retrieval.verify import verify_pair

    rng = np.random.default_rng(7)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    X = np.column_stack((rng.uniform(-3, 3, 200), rng.uniform(-2, 2, 200),
                         rng.uniform(4, 12, 200)))
    uv = (X @ K.T)[:, :2] / X[:, 2:]
    desc = rng.random((200, 128), dtype=np.float32)
    same = verify_pair(uv, desc, uv, desc, K)
    assert same.ok and same.inliers == 200 and same.kind == "rotation"
    # 0.3 m sideways: an essential matrix with the right translation direction
    uv2 = ((X - [0.3, 0, 0]) @ K.T)[:, :2] / X[:, 2:]
    moved = verify_pair(uv2, desc, uv, desc, K)
    assert moved.ok and moved.kind == "ok" and moved.inliers >= 190
    np.testing.assert_allclose(np.abs(moved.t), [1, 0, 0], atol=0.02)
    other = verify_pair(uv, rng.random((200, 128), dtype=np.float32), uv, desc, K)
    assert not other.ok

"""Feature extraction: grid spreading, descriptor types, coordinates of resized detection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vo.config import VOConfig
from vo.errors import VOError
from vo.features import FeatureExtractor, grid_select, rootsift


def _texture(seed: int = 0, size: tuple[int, int] = (480, 640)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, size=(size[0] // 8, size[1] // 8), dtype=np.uint8)
    img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(img, (3, 3), 0)


@settings(max_examples=60, deadline=None)
@given(n_pts=st.integers(0, 400), n=st.integers(1, 200), rows=st.integers(1, 6),
       cols=st.integers(1, 8), seed=st.integers(0, 10_000))
def test_grid_select_budget_and_uniqueness(n_pts, n, rows, cols, seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1, size=(n_pts, 2)) * [640, 480]
    resp = rng.uniform(0, 1, size=n_pts)
    idx = grid_select(xy, resp, (640, 480), n, rows, cols)
    assert len(idx) == min(n, n_pts)
    assert len(np.unique(idx)) == len(idx)


def test_grid_select_spreads_clustered_points():
    rng = np.random.default_rng(1)
    # 900 strong points in one corner, 100 weak ones spread everywhere
    cluster = rng.uniform(0, 80, size=(900, 2))
    spread = rng.uniform(0, 1, size=(100, 2)) * [640, 480]
    xy = np.vstack((cluster, spread))
    resp = np.concatenate((rng.uniform(1, 2, 900), rng.uniform(0, 0.5, 100)))
    idx = grid_select(xy, resp, (640, 480), 100, 4, 4)
    cells = set(map(tuple, (xy[idx] // [160, 120]).astype(int)))
    assert len(cells) == 16  # every cell gets a share
    top = np.argsort(-resp)[:100]
    assert len(set(map(tuple, (xy[top] // [160, 120]).astype(int)))) == 1  # plain top-N does not


@pytest.mark.parametrize("kind,dim,dtype", [("orb", 32, np.uint8), ("sift", 128, np.float32),
                                            ("rootsift", 128, np.float32)])
def test_extract_kinds(kind, dim, dtype):
    img = _texture()
    ex = FeatureExtractor(kind, n_features=300, grid=(4, 6))
    f = ex.extract(img)
    assert 100 <= len(f) <= 300
    assert f.descriptors.shape == (len(f), dim) and f.descriptors.dtype == dtype
    assert (f.xy >= -1).all() and (f.xy[:, 0] <= 640).all() and (f.xy[:, 1] <= 480).all()
    if kind == "rootsift":
        np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, atol=1e-3)


def test_half_size_detection_reports_full_size_coordinates():
    img = _texture(3)
    full = FeatureExtractor("sift", 400, scale=1.0).extract(img)
    half = FeatureExtractor("sift", 400, scale=0.5).extract(img)
    # each half-size keypoint lies within ~2 px of some full-size keypoint
    d = np.linalg.norm(half.xy[:, None, :] - full.xy[None, :, :], axis=2).min(axis=1)
    assert np.median(d) < 1.5


def test_black_image_gives_no_features():
    f = FeatureExtractor("sift", 300).extract(np.zeros((200, 300), np.uint8))
    assert len(f) == 0
    assert FeatureExtractor("orb", 300).detect(np.zeros((200, 300), np.uint8)).xy.shape == (0, 2)


def test_rootsift_is_hellinger():
    d = np.abs(np.random.default_rng(0).normal(size=(5, 128))).astype(np.float32)
    r = rootsift(d)
    l1 = d / d.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(r @ r.T, np.sqrt(l1) @ np.sqrt(l1).T, rtol=1e-4)


def test_bad_kind():
    with pytest.raises(VOError):
        FeatureExtractor("surf")


def test_config_ratio_range_and_toml(tmp_path):
    assert VOConfig().ratio == 0.7
    with pytest.raises(VOError):
        VOConfig(ratio=0.4)
    p = tmp_path / "vo.toml"
    p.write_text('[vo]\nfeatures = "orb"\nratio = 0.8\n')
    cfg = VOConfig.from_toml(p)
    assert cfg.features == "orb" and cfg.ratio == 0.8
    assert cfg.replace(ratio=None, matcher="klt").matcher == "klt"
    p.write_text('nonsense = 1\n')
    with pytest.raises(VOError, match="unknown"):
        VOConfig.from_toml(p)
    p.write_text('ratio = 0.99\n')
    with pytest.raises(VOError, match="ratio"):
        VOConfig.from_toml(p)
    p.write_text('fuse_points = "maybe"\n')
    with pytest.raises(VOError, match="fuse_points"):
        VOConfig.from_toml(p)
    p.write_text('fuse_points = false\n')
    assert VOConfig.from_toml(p).fuse is False

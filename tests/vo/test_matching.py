"""Descriptor matching: ratio test, mutual check, BF and FLANN for binary and float descriptors,
and KLT tracking with the forward-backward check."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vo.matching import DescriptorMatcher, ratio_test
from vo.tracking import KLTTracker, occupancy_mask


def _float_desc(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 100, size=(n, 128)).astype(np.float32)


def _binary_desc(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(n, 32), dtype=np.uint8)


def test_ratio_test():
    assert ratio_test(np.array([1.0, 6.0]), np.array([2.0, 7.0]), 0.7).tolist() == [True, False]


@pytest.mark.parametrize("method", ["bf", "flann"])
@pytest.mark.parametrize("binary", [False, True])
def test_permuted_copy_is_matched(method, binary):
    n = 300
    train = _binary_desc(n) if binary else _float_desc(n)
    perm = np.random.default_rng(5).permutation(n)
    query = train[perm].copy()
    if not binary:
        query += np.random.default_rng(6).normal(0, 0.5, query.shape).astype(np.float32)
    m = DescriptorMatcher(method, binary=binary, ratio=0.7).match(query, train)
    assert m.n_candidates >= 0.95 * n
    assert len(m) >= 0.9 * n
    assert np.mean(perm[m.query_idx] == m.train_idx) > 0.98


def test_ratio_test_rejects_ambiguous_and_counts():
    base = _float_desc(100, 1)
    train = np.vstack((base, base + 0.01))          # every descriptor has a near twin
    m = DescriptorMatcher("bf", ratio=0.7).match(base + 0.5, train)
    assert m.n_candidates == 100
    assert m.n_after_ratio == 0 and len(m) == 0


def test_mutual_check_and_unique_train():
    train = _float_desc(50, 2)
    query = np.vstack((train[:10] + 0.1, train[:10] + 0.2))   # two queries per train row
    m = DescriptorMatcher("bf", ratio=0.95, mutual=True).match(query, train)
    assert len(np.unique(m.train_idx)) == len(m.train_idx)
    assert len(m) == 10 and set(m.query_idx.tolist()) == set(range(10))


def test_empty_inputs():
    dm = DescriptorMatcher("bf")
    assert len(dm.match(None, _float_desc(5))) == 0
    assert len(dm.match(np.zeros((0, 128), np.float32), _float_desc(5))) == 0


def test_klt_tracks_shift_and_rejects_occluded():
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (240, 320), dtype=np.uint8), (5, 5), 0)
    shifted = np.roll(img, (3, 5), axis=(0, 1))
    other = cv2.GaussianBlur(rng.integers(0, 255, (240, 320), dtype=np.uint8), (5, 5), 0)
    shifted[:, 200:] = other[:, 200:]                     # right part: something else
    pts = np.array([[x, y] for x in range(30, 290, 20) for y in range(30, 210, 20)], float)
    k = KLTTracker(window=21, levels=2, fb_max_px=1.0)
    res = k.track(k.prepare(img), k.prepare(shifted), pts)
    left = pts[:, 0] < 180
    assert res.ok[left].mean() > 0.9
    assert np.abs(res.xy[res.ok & left] - pts[res.ok & left] - [5, 3]).max() < 0.2
    gone = pts[:, 0] > 220
    unchecked = KLTTracker(window=21, levels=2, fb_max_px=1e9)
    res_unchecked = unchecked.track(img, shifted, pts)
    # the forward-backward check rejects most tracks into the replaced area (LK alone keeps them)
    assert res_unchecked.ok[gone].mean() > 0.9
    assert res.ok[gone].mean() < 0.5
    m = occupancy_mask((240, 320), pts[:1], 5)
    assert m[30, 30] == 0 and m[100, 100] == 255

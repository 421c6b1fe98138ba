"""Patch alignment: translation-only LK against translation + scale (``align_scaled``)."""

from __future__ import annotations

import cv2
import numpy as np

from vo.tracking import KLTTracker, align_scaled


def _texture(seed: int = 3, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, size).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _zoomed(img: np.ndarray, s: float, c: tuple[float, float]) -> np.ndarray:
    M = np.array([[s, 0, c[0] * (1 - s)], [0, s, c[1] * (1 - s)]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC)


def _points(n: int = 60, seed: int = 4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack((rng.uniform(110, 210, n), rng.uniform(80, 160, n)))


def test_patches_that_grew_align_with_their_scale() -> None:
    img0 = _texture()
    c = (160.0, 120.0)
    s = 1.35                               # the patch is 35 % larger in the second image
    img1 = _zoomed(img0, s, c)
    p0 = _points()
    truth = np.asarray(c) + s * (p0 - np.asarray(c))
    rng = np.random.default_rng(5)
    init = truth + rng.uniform(-1.5, 1.5, truth.shape)     # a keypoint's error at half size
    tr = align_scaled(img0.astype(np.float32), img1.astype(np.float32), p0, init,
                      np.full(len(p0), s * 1.1))             # size ratio 10 % off
    err = np.linalg.norm(tr.xy - truth, axis=1)
    # measured: all 60 aligned, median error 0.024 px, worst 0.065 px (the cubic warp against
    # bilinear sampling; at scale 1.0 the median is 0.006 px)
    assert tr.ok.mean() >= 0.95
    assert np.median(err[tr.ok]) < 0.05 and err[tr.ok].max() < 0.15
    lk = KLTTracker(11, 1, 1.0).track(img0, img1, p0, init=init)
    lk_err = np.linalg.norm(lk.xy - truth, axis=1)
    lk_good = lk.ok & (lk_err < 0.15)
    # translation-only LK at this scale change: measured 20 of 60 pass its checks, none within
    # 0.15 px (median error 0.67 px); at 1.1: 26 within 0.15 px
    assert lk_good.sum() < 0.5 * (tr.ok & (err < 0.15)).sum()


def test_unrelated_patches_are_refused() -> None:
    img0 = _texture(3)
    img1 = _texture(11)                    # another texture: nothing to align to
    p0 = _points()
    tr = align_scaled(img0.astype(np.float32), img1.astype(np.float32), p0, p0.copy(),
                      np.ones(len(p0)))
    assert tr.ok.mean() < 0.1              # measured 1 of 60 (ZNCC >= 0.8 by chance)


def test_align_scaled_without_points() -> None:
    img = _texture().astype(np.float32)
    tr = align_scaled(img, img, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    assert tr.xy.shape == (0, 2) and tr.ok.shape == (0,)

"""Procedural, seeded textures (numpy + OpenCV only): value noise, tileable grain, facades."""

from __future__ import annotations

import cv2
import numpy as np


def value_noise(shape: tuple[int, int], cell_px: float, rng: np.random.Generator,
                octaves: int = 3) -> np.ndarray:
    """Smooth fractal noise in about [-1, 1] (float32), features of ``cell_px`` pixels and finer."""
    h, w = shape
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    cell = float(cell_px)
    for _ in range(octaves):
        gh, gw = max(2, int(np.ceil(h / cell)) + 2), max(2, int(np.ceil(w / cell)) + 2)
        g = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
        up = cv2.resize(g, (int(gw * cell), int(gh * cell)), interpolation=cv2.INTER_CUBIC)
        out += amp * up[:h, :w]
        total += amp
        amp *= 0.5
        cell = max(1.0, cell / 2)
    return out / total


def speckle(shape: tuple[int, int], density: float, radius_px: float,
            rng: np.random.Generator) -> np.ndarray:
    """Sharp random blobs (leaves, grit, dirt) in about [-1, 1] (float32): impulses of random sign
    at ``density`` per pixel, each spread to a blob of ``radius_px``. Gives a feature detector
    plenty of distinct, well-localised blobs."""
    imp = np.zeros(shape, np.float32)
    n = int(shape[0] * shape[1] * density)
    ys, xs = rng.integers(0, shape[0], n), rng.integers(0, shape[1], n)
    imp[ys, xs] = rng.uniform(-1.0, 1.0, n).astype(np.float32)
    k = max(1, int(round(radius_px)))
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)).astype(np.float32)
    out = cv2.filter2D(imp, -1, ker)
    return np.clip(cv2.GaussianBlur(out, (0, 0), 0.6), -1.0, 1.0)


def tileable_grain(size: int, rng: np.random.Generator, slope: float = 1.3) -> np.ndarray:
    """Periodic grey grain (uint8, mean 128) from a power-law spectrum with random phases, plus
    sparse pebbles: asphalt/synthetic-surface detail for the ground close to the camera."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    amp = f ** (-slope)
    amp[0, 0] = 0.0
    amp[f > 0.35] *= 0.3
    spec = amp * np.exp(2j * np.pi * rng.uniform(0, 1, amp.shape))
    g = np.fft.irfft2(spec, s=(size, size))
    g = g / g.std()
    img = 128 + 22 * g
    # granules: small bright and dark dots, sharp enough for a feature detector close up
    n = size * size // 300
    ys, xs = rng.integers(0, size, n), rng.integers(0, size, n)
    val = rng.choice([-1.0, 1.0], n) * rng.uniform(20, 55, n)
    rad = rng.integers(1, 4, n)
    peb = np.zeros((size, size), np.float32)
    for y, x, v, r in zip(ys, xs, val, rad, strict=True):
        cv2.circle(peb, (int(x), int(y)), int(r), float(v), -1, cv2.LINE_AA)
    img = img + cv2.GaussianBlur(peb, (0, 0), 0.6)
    return np.clip(img, 30, 230).astype(np.uint8)


def mip_levels(img: np.ndarray, n: int) -> list[np.ndarray]:
    out = [img]
    for _ in range(n - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def colour(rng: np.random.Generator, base: tuple[float, float, float], jitter: float) -> np.ndarray:
    return np.clip(np.asarray(base, np.float32) + rng.uniform(-jitter, jitter, 3), 0, 255)

"""Metric scale and position of a monocular trajectory from verified map retrievals.

Each verified retrieval pairs a VO camera centre (arbitrary units and frame) with a camera
position in the map's frame (metres). Over a sliding window of retrievals a similarity
(s, R, t) is fitted robustly (Umeyama, then iteratively reweighted with a Cauchy kernel and
outliers beyond 3 robust sigmas dropped), so one wrong retrieval moves nothing and no single
frame decides the scale. Every trajectory row takes the fit of the window centred on its nearest
retrieval: relative motion from the VO, scale and position from the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from retrieval import RetrievalError


@dataclass(frozen=True)
class SimilarityFit:
    s: float
    R: np.ndarray
    t: np.ndarray
    sigma_s: float        # standard deviation of s (bootstrap over the window's inliers)
    n: int                # retrievals in the window
    n_inliers: int        # kept by the robust fit
    rms_m: float          # RMS residual of the inliers (metres)

    def apply(self, T_wc: np.ndarray) -> np.ndarray:
        """VO camera-to-world poses (N x 4 x 4) -> metric poses in the map's frame."""
        T = np.array(T_wc, dtype=np.float64, copy=True)
        T[..., :3, :3] = self.R @ T[..., :3, :3]
        T[..., :3, 3] = self.s * (T[..., :3, 3] @ self.R.T) + self.t
        return T


def umeyama(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None
            ) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted least-squares similarity dst ~ s R src + t (Umeyama 1991)."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    w = np.ones(len(src)) if w is None else np.asarray(w, np.float64)
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    a, b = src - ms, dst - md
    C = (b * w[:, None]).T @ a
    U, S, Vt = np.linalg.svd(C)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = float(w @ (a * a).sum(1))
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s, R, md - s * R @ ms


def robust_similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None,
                      fixed_scale: float | None = None, iters: int = 10, n_boot: int = 40,
                      seed: int = 0) -> SimilarityFit:
    """Cauchy-IRLS similarity of ``src`` -> ``dst`` (N x 3 each, N >= 3, not collinear).

    ``fixed_scale``: fit only R, t with the scale given (a metric VO from the camera height)."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    n = len(src)
    if n < 3:
        raise RetrievalError(f"a similarity needs at least 3 retrievals, got {n}")
    w0 = np.ones(n) if weights is None else np.asarray(weights, np.float64)

    def fit(idx: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        if fixed_scale is None:
            return umeyama(src[idx], dst[idx], w)
        s = fixed_scale
        _, R, _ = umeyama(s * src[idx], dst[idx], w)
        ww = w / w.sum()
        return s, R, ww @ dst[idx] - s * (ww @ src[idx]) @ R.T

    keep = np.ones(n, dtype=bool)
    w = w0.copy()
    all_idx = np.arange(n)
    s, R, t = fit(all_idx, w)
    for _ in range(iters):
        r = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
        sig = max(1.4826 * float(np.median(r[keep])), 1e-3)
        keep = r <= 3.0 * sig
        if keep.sum() < 3:
            keep = r <= np.sort(r)[2]
        c = 2.385 * sig                         # Cauchy kernel width (95 % efficiency)
        w = w0 * keep / (1.0 + (r / c) ** 2)
        s, R, t = fit(all_idx[keep], w[keep])
    r = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
    ki = all_idx[keep]
    rng = np.random.default_rng(seed)
    boot = []
    if fixed_scale is None and len(ki) >= 4:
        for _ in range(n_boot):
            b = rng.choice(ki, len(ki), replace=True)
            if np.linalg.matrix_rank(src[b] - src[b].mean(0), tol=1e-9) < 2:
                continue
            boot.append(umeyama(src[b], dst[b], w[b] + 1e-12)[0])
    sigma = float(np.std(boot)) if len(boot) >= 5 else float("nan")
    return SimilarityFit(float(s), R, t, sigma, n, int(keep.sum()),
                         float(np.sqrt(np.mean(r[keep] ** 2))))


@dataclass(frozen=True)
class ScaleTrack:
    """The windowed fits: one per retrieval that centres a usable window."""

    rows: np.ndarray                  # trajectory row of each window's centre retrieval
    fits: tuple[SimilarityFit, ...]
    row_fit: np.ndarray               # per trajectory row: index into ``fits``


def windowed_similarity(traj_rows: np.ndarray, vo_centres: np.ndarray, map_pos: np.ndarray,
                        weights: np.ndarray, n_rows: int, window: int = 40,
                        fixed_scale: float | None = None, min_spread: float = 0.0,
                        min_map_spread: float = 0.5) -> ScaleTrack:
    """Fit a similarity in each window of ``window`` consecutive retrievals (centred on each
    retrieval) and give every trajectory row the fit of its nearest retrieval.

    ``traj_rows``: trajectory row of each retrieval, ascending; ``vo_centres``: the VO camera
    centre at that row; ``map_pos``: the retrieved position (metres). Windows whose VO centres
    span less than ``min_spread`` (VO units) are unusable (scale unobservable); rows near them
    take the nearest usable window."""
    rows = np.asarray(traj_rows)
    m = len(rows)
    if m < 3:
        raise RetrievalError(f"only {m} verified retrievals; at least 3 are needed for a metric "
                             "scale (is the run on the map's route?)")
    half = max(window // 2, 2)
    fits, centres = [], []
    for c in range(m):
        a = max(0, min(c - half, m - 2 * half))
        b = min(m, a + 2 * half + 1)
        src, dst = vo_centres[a:b], map_pos[a:b]
        if b - a < 3:
            continue
        spread = float(np.sqrt(np.linalg.eigvalsh(np.cov(src.T))[-1]))
        dspread = float(np.sqrt(np.linalg.eigvalsh(np.cov(dst.T))[-1]))
        # a window whose retrieved positions do not move (the run is off the map's route, or
        # every query found the same map frame) fixes no scale
        if spread <= min_spread or dspread < min_map_spread:
            continue
        f = robust_similarity(src, dst, weights[a:b], fixed_scale)
        if not (np.isfinite(f.s) and f.s > 0):
            continue
        fits.append(f)
        centres.append(rows[c])
    if not fits:
        raise RetrievalError("no window of verified retrievals spans enough motion in the map "
                             f"(>= {min_map_spread} m) to fix the scale")
    centres = np.asarray(centres)
    all_rows = np.arange(n_rows)
    j = np.clip(np.searchsorted(centres, all_rows), 1, max(len(centres) - 1, 1))
    if len(centres) == 1:
        near = np.zeros(n_rows, dtype=np.int64)
    else:
        near = np.where(np.abs(all_rows - centres[j - 1]) <= np.abs(centres[j] - all_rows),
                        j - 1, j)
    return ScaleTrack(centres, tuple(fits), near.astype(np.int64))


def apply_track(poses: np.ndarray, track: ScaleTrack) -> np.ndarray:
    """Metric poses: each row through the fit of its window."""
    out = np.empty_like(np.asarray(poses, dtype=np.float64))
    for k, f in enumerate(track.fits):
        sel = track.row_fit == k
        if sel.any():
            out[sel] = f.apply(poses[sel])
    return out

"""Sub-pixel fit of a lane marking's centre line near a coarse (Hough) line.

The Hough line is quantised (1 px, 1 degree) and usually sits on one edge of the marking. Along
it, profiles of the marking channel are sampled perpendicular to the line; in each profile the
marking centre is the midpoint of the two half-height crossings around the peak (a bright band
with darker floor on BOTH sides, so plain step edges such as a desk or kerb are rejected). A
robust straight line through those centres, trimmed from the far end until it is straight within
``straight_tol_px``, is the boundary segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lanefollow.config import LaneConfig
from lanefollow.lines import Segment, clip_line
from lanefollow.preprocess import Prepared


@dataclass(frozen=True)
class MarkingFit:
    segment: Segment       # bottom point first
    support: int           # profiles that found the marking
    rms: float             # rms of the centres about the segment (px)
    contrast: float        # median marking contrast (channel units)


def _profiles(prep: Prepared, p0: np.ndarray, d: np.ndarray, n: np.ndarray, ts: np.ndarray,
              offs: np.ndarray, excluded: list[tuple[float, float, float, float]]) -> np.ndarray:
    """Channel values at p0 + t d + o n (rows: t, columns: o); NaN outside the ROI."""
    xs = p0[0] + ts[:, None] * d[0] + offs[None, :] * n[0]
    ys = p0[1] + ts[:, None] * d[1] + offs[None, :] * n[1]
    mx = (xs - prep.x0).astype(np.float32)
    my = (ys - prep.y0).astype(np.float32)
    h, w = prep.marks.shape
    prof = cv2.remap(prep.marks, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    outside = (mx < 0) | (mx > w - 1) | (my < 0) | (my > h - 1)
    for ex0, ey0, ex1, ey1 in excluded:
        outside |= (xs >= ex0) & (xs <= ex1) & (ys >= ey0) & (ys <= ey1)
    prof[outside] = np.nan
    return prof


def _nanmean(a: np.ndarray) -> np.ndarray:
    """Row means ignoring NaN (NaN for all-NaN rows), without numpy's slow nan-functions."""
    fin = np.isfinite(a)
    n = fin.sum(axis=1)
    tot = np.where(fin, a, 0.0).sum(axis=1)
    with np.errstate(all="ignore"):
        return np.where(n > 0, tot / np.maximum(n, 1), np.nan)


def _polyfit(t: np.ndarray, c: np.ndarray, deg: int) -> np.ndarray:
    """Least-squares polynomial coefficients, lowest order first (normal equations; t is
    centred and scaled first, so they are well conditioned)."""
    t0, s = float(t.mean()), float(np.ptp(t)) or 1.0
    u = (t - t0) / s
    if deg == 1:
        suu = float(u @ u)
        b_u = float(u @ c) / suu if suu > 1e-12 else 0.0
        a_u = float(c.mean())
        return np.array([a_u - b_u * t0 / s, b_u / s])
    V = np.vander(u, deg + 1, increasing=True)
    coef_u = np.linalg.solve(V.T @ V + 1e-12 * np.eye(deg + 1), V.T @ c)
    a, b, q = coef_u  # back to powers of t
    return np.array([a - b * t0 / s + q * t0 * t0 / (s * s), b / s - 2 * q * t0 / (s * s),
                     q / (s * s)])


def _polyval(coef: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(t, dtype=np.float64)
    for k in coef[::-1]:
        out = out * t + k
    return out


def _centres(prof: np.ndarray, offs: np.ndarray, cfg: LaneConfig,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per profile: centre offset, validity and contrast."""
    n_t, n_o = prof.shape
    q = max(2, n_o // 5)
    bg_l, bg_r = _nanmean(prof[:, :q]), _nanmean(prof[:, -q:])
    c_lo, c_hi = n_o // 4, n_o - n_o // 4
    central = prof[:, c_lo:c_hi]
    filled = np.where(np.isnan(central), -np.inf, central)
    ip = np.argmax(filled, axis=1) + c_lo
    peak = prof[np.arange(n_t), ip]
    bg = 0.5 * (bg_l + bg_r)
    half = 0.5 * (peak + bg)
    contrast = peak - np.maximum(bg_l, bg_r)
    below = (prof < half[:, None]) | np.isnan(prof)
    idx = np.arange(n_o)[None, :]
    jl = np.where(below & (idx < ip[:, None]), idx, -1).max(axis=1)
    jr = np.where(below & (idx > ip[:, None]), idx, n_o).min(axis=1)
    ok = (jl >= 0) & (jr < n_o) & np.isfinite(contrast) & (contrast >= cfg.ridge_min_contrast)
    ok &= (bg_l < half) & (bg_r < half)
    rows = np.arange(n_t)
    jl_c, jr_c = np.clip(jl, 0, n_o - 2), np.clip(jr, 1, n_o - 1)
    with np.errstate(all="ignore"):
        a0, a1 = prof[rows, jl_c], prof[rows, jl_c + 1]
        xl = jl_c + (half - a0) / (a1 - a0)
        b0, b1 = prof[rows, jr_c - 1], prof[rows, jr_c]
        xr = jr_c - 1 + (b0 - half) / (b0 - b1)
    step = offs[1] - offs[0]
    with np.errstate(all="ignore"):
        centre = offs[0] + 0.5 * (xl + xr) * step
        width = (xr - xl) * step
    span = offs[-1] - offs[0]
    ok &= np.isfinite(centre) & (width > 0) & (width <= cfg.ridge_max_width * span)
    return centre, ok, contrast


def _runs(ok: np.ndarray, min_run: int) -> np.ndarray:
    """``ok`` with runs shorter than ``min_run`` removed."""
    if min_run <= 1 or not ok.any():
        return ok
    padded = np.concatenate(([0], ok.astype(np.int8), [0]))
    d = np.diff(padded)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out = np.zeros_like(ok)
    for s, e in zip(starts, ends, strict=True):
        if e - s >= min_run:
            out[s:e] = True
    return out


def _robust_line(t: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares c = a + b t with outliers (3 sigma of the MAD) dropped; (coef, inliers)."""
    keep = np.ones(t.size, bool)
    coef = np.zeros(2)
    for _ in range(4):
        if keep.sum() < 3:
            break
        coef = _polyfit(t[keep], c[keep], 1)
        a, b = coef
        r = c - (a + b * t)
        mad = np.median(np.abs(r[keep])) * 1.4826
        new = np.abs(r) <= max(3.0 * mad, 0.5)
        if np.array_equal(new, keep):
            break
        keep = new
    return coef, keep


def _straight_range(t: np.ndarray, c: np.ndarray, tol: float, min_span: float) -> np.ndarray:
    """Mask of the samples kept after trimming the far end until the centres are straight.

    For centres on a parabola with second coefficient q over a span L, the best straight line
    misses them by up to |q| L^2 / 6 (at the ends), so the span allowed by ``tol`` is
    sqrt(6 tol / |q|); a few rounds settle it when the bend is not a parabola."""
    t_lo, t_hi = float(t.min()), float(t.max())
    for _ in range(6):
        sel = t <= t_hi
        span = t_hi - t_lo
        if sel.sum() < 6 or span < min_span:
            break
        q = abs(float(_polyfit(t[sel], c[sel], 2)[2]))
        allowed = math.sqrt(6.0 * tol / q) if q > 1e-12 else math.inf
        if span <= allowed * 1.02:
            break
        t_hi = t_lo + max(min(allowed, 0.9 * span), 0.5 * span)
    return t <= t_hi


def fit_marking(prep: Prepared, angle: float, x_ref: float, y_ref: float, cfg: LaneConfig,
                passes: int = 2) -> MarkingFit | None:
    """The marking centre line near the coarse line, or None when no marking supports it."""
    w_img, h_img = prep.image_size
    roi_h = prep.marks.shape[0]
    box = (float(prep.x0), float(prep.y0), float(prep.x0 + prep.marks.shape[1] - 1),
           float(prep.y0 + roi_h - 1))
    excluded = [(fx0 * w_img, fy0 * h_img, fx1 * w_img, fy1 * h_img)
                for fx0, fy0, fx1, fy1 in cfg.exclude]
    hw = max(3.0, cfg.ridge_halfwidth * w_img)
    ostep = 0.5 if hw <= 12 else 1.0
    offs = np.arange(-hw, hw + 1e-9, ostep)
    min_support = max(5, int(cfg.ridge_min_support * roi_h))
    min_len = max(4.0, cfg.min_length * roi_h)
    fit: MarkingFit | None = None
    for _ in range(passes):
        seg = clip_line(angle, x_ref, y_ref, box)
        if seg is None:
            return fit
        p0 = np.array(seg[:2])
        p1 = np.array(seg[2:])
        length = float(np.hypot(*(p1 - p0)))
        if length < min_len:
            return fit
        d = (p1 - p0) / length
        n = np.array([-d[1], d[0]])
        ts = np.arange(0.0, length, 1.0)
        prof = _profiles(prep, p0, d, n, ts, offs, excluded)
        centre, ok, contrast = _centres(prof, offs, cfg)
        ok = _runs(ok, 3)
        if ok.sum() < min_support:
            return fit
        t, c = ts[ok], centre[ok]
        coef, inl = _robust_line(t, c)
        t, c = t[inl], c[inl]
        if t.size < min_support:
            return fit
        keep = _straight_range(t, c, cfg.straight_tol_px, min_len)
        t, c = t[keep], c[keep]
        if t.size < min_support or t.max() - t.min() < min_len:
            return fit
        coef, inl = _robust_line(t, c)
        t, c = t[inl], c[inl]
        a, b = coef
        pb = p0 + t.min() * d + (a + b * t.min()) * n
        pt = p0 + t.max() * d + (a + b * t.max()) * n
        rms = float(np.sqrt(np.mean((c - (a + b * t)) ** 2)))
        if rms > cfg.ridge_max_rms:
            return fit
        contrast_med = float(np.median(contrast[ok]))
        fit = MarkingFit((float(pb[0]), float(pb[1]), float(pt[0]), float(pt[1])),
                         int(t.size), rms, contrast_med)
        # next pass samples along the refined line, over the whole ROI again (not needed when
        # the coarse line was already on the marking centre)
        if max(abs(a), abs(a + b * length)) < 0.5:
            break
        angle = math.atan2(pt[0] - pb[0], pb[1] - pt[1])
        x_ref = float(pb[0] - (y_ref - pb[1]) * math.tan(angle))
    return fit

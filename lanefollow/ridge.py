"""Sub-pixel fit of a lane marking's centre line near a coarse (Hough) line.

The Hough line is quantised (1 px, 1 degree) and usually sits on one edge of the marking. Along
it, profiles of the marking channel are sampled perpendicular to the line; in each profile the
marking centre is the midpoint of the two half-height crossings around the peak (a bright band
with darker floor on BOTH sides, so plain step edges such as a desk or kerb are rejected). A
robust straight line through those centres, trimmed from the far end until it is straight within
``straight_tol_px``, is the boundary segment. In a bend the Hough line is often the tangent of the
far part, so the marking is first followed down to its near end in short chunks along its local
tangent. The profile window widens with the distance below the horizon (``ridge_per_row``): a
marking near the kart is many times wider than one near the horizon.

A boundary whose side is known also has a one-sided (step) model: a line painted against a bright
kerb stripe merges with it into one wide band, or a step to the window's end, so no ridge shows.
Then the line's centre is half a marking width (``marking_width_cm``, in px from the camera
geometry) outward of the band's lane-side edge, provided the band is paint-bright (shadow, puddle
and surface edges are steps too, but dull). When the straight-near trim keeps little of a line
whose far part alone is straight (``far_straight``), the near piece was a disturbance (a shadow
across half the line, worn paint) and the line through the far part is kept instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
              offs: np.ndarray, excluded: list[tuple[float, float, float, float]],
              smooth: int = 0) -> tuple[np.ndarray, bool]:
    """Channel values at p0 + t d + o n (rows: t, columns: o); NaN outside the ROI; and whether
    any sample is NaN. ``offs`` is (T, O): the offsets of each profile (they may widen towards
    the kart)."""
    xs = p0[0] + ts[:, None] * d[0] + offs * n[0]
    ys = p0[1] + ts[:, None] * d[1] + offs * n[1]
    mx = (xs - prep.x0).astype(np.float32)
    my = (ys - prep.y0).astype(np.float32)
    h, w = prep.marks.shape
    prof = cv2.remap(prep.marks, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # each profile is a straight run of samples: its two end samples bound it
    ends_x, ends_y = mx[:, [0, -1]], my[:, [0, -1]]
    some_out = bool(ends_x.min() < 0 or ends_x.max() > w - 1 or ends_y.min() < 0
                    or ends_y.max() > h - 1)
    if some_out or excluded:
        outside = (mx < 0) | (mx > w - 1) | (my < 0) | (my > h - 1)
        for ex0, ey0, ex1, ey1 in excluded:
            outside |= (xs >= ex0) & (xs <= ex1) & (ys >= ey0) & (ys <= ey1)
        some_out = bool(outside.any())
        if some_out:
            prof[outside] = np.nan
    if smooth > 1 and len(ts) >= smooth:
        # average neighbouring profiles along the line: worn paint and texture are noise
        # along it, the marking is not
        prof = _nan_running_mean(prof, smooth)
    return prof, some_out


def _nan_running_mean(a: np.ndarray, k: int) -> np.ndarray:
    """Mean over ``k`` neighbouring rows ignoring NaN; NaN stays NaN."""
    fin = np.isfinite(a)
    v = np.where(fin, a, 0.0)
    r = k // 2
    pad_v = np.pad(v, ((r + 1, r), (0, 0)))
    pad_n = np.pad(fin.astype(np.float32), ((r + 1, r), (0, 0)))
    cs_v, cs_n = np.cumsum(pad_v, axis=0), np.cumsum(pad_n, axis=0)
    tot = cs_v[k:] - cs_v[:-k]
    cnt = cs_n[k:] - cs_n[:-k]
    with np.errstate(all="ignore"):
        out = (tot / np.maximum(cnt, 1.0)).astype(np.float32)
    out[~fin] = np.nan
    return out


def _nanmean(a: np.ndarray, has_nan: bool = True, nan: np.ndarray | None = None,
             ) -> np.ndarray:
    """Row means ignoring NaN (NaN for all-NaN rows), without numpy's slow nan-functions
    (``nan``: ``a``'s NaN mask when known)."""
    if not has_nan:
        return a.sum(axis=1).astype(np.float64) / a.shape[1]
    fin = ~(np.isnan(a) if nan is None else nan)  # (the profiles hold no infinities)
    n = np.count_nonzero(fin, axis=1)
    tot = np.where(fin, a, 0.0).sum(axis=1)
    return np.where(n > 0, tot / np.maximum(n, 1), np.nan)


def _polyfit(t: np.ndarray, c: np.ndarray, deg: int) -> np.ndarray:
    """Least-squares polynomial coefficients, lowest order first (normal equations; t is
    centred and scaled first, so they are well conditioned)."""
    coef_u, t0, s = _polyfit_u(t, c, deg)
    if deg == 1:
        a_u, b_u = coef_u
        return np.array([a_u - b_u * t0 / s, b_u / s])
    a, b, q = coef_u  # back to powers of t
    return np.array([a - b * t0 / s + q * t0 * t0 / (s * s), b / s - 2 * q * t0 / (s * s),
                     q / (s * s)])


def _polyfit_u(t: np.ndarray, c: np.ndarray, deg: int,
               ) -> tuple[tuple[float, ...], float, float]:
    """Coefficients in u = (t - t0) / s (lowest order first), t0 and s: the 2x2 / 3x3 normal
    equations solved in closed form (one small solve per call was most of its time)."""
    n = t.size
    t0 = float(t.sum()) / n
    s = float(t.max() - t.min()) or 1.0
    u = (t - t0) / s
    suu = float(u @ u)
    sc = float(c.sum())
    suc = float(u @ c)
    if deg == 1:
        b_u = suc / suu if suu > 1e-12 else 0.0
        return (sc / n, b_u), t0, s
    u2 = u * u
    su = float(u.sum())
    su3 = float(u2 @ u)
    su4 = float(u2 @ u2)
    su2c = float(u2 @ c)
    e = 1e-12
    # symmetric 3x3 [[n, su, suu], [su, suu, su3], [suu, su3, su4]] (+ e I) by Cramer's rule
    m00, m01, m02, m11, m12, m22 = n + e, su, suu, suu + e, su3, su4 + e
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    if abs(det) < 1e-300:
        return (sc / n, suc / suu if suu > 1e-12 else 0.0, 0.0), t0, s
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    a = (c00 * sc + c01 * suc + c02 * su2c) / det
    b = (c01 * sc + c11 * suc + c12 * su2c) / det
    q = (c02 * sc + c12 * suc + c22 * su2c) / det
    return (a, b, q), t0, s


def _centres(prof: np.ndarray, offs: np.ndarray, cfg: LaneConfig, outward: int = 0,
             half_line: np.ndarray | None = None, paint: float = 255.0, has_nan: bool = True,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per profile: centre offset, validity and contrast (``has_nan``: whether ``prof`` may
    hold NaN samples; False takes the faster path for profiles wholly inside the ROI).

    Two-sided ridge model first. When ``outward`` (+1/-1: the side of the profile away from the
    lane, along the offsets) and ``half_line`` (half the expected marking width per profile, px)
    are given, a profile whose ridge fails or is much wider than a marking takes the one-sided
    step model instead (see :func:`_step_centres`): a line painted against a bright kerb merges
    with it into one band (or a step to the window's end), and the ridge's centre is then the
    band's, not the line's. Values of profiles that are not valid are undefined."""
    centre, ok, contrast, width = _ridge_centres(prof, offs, cfg, has_nan)
    if outward and half_line is not None:
        # (the pre-processing blur widens a narrow marking by up to about 2 sigma)
        sigma = 0.3 * ((max(cfg.blur_ksize, 1) - 1) * 0.5 - 1.0) + 0.8  # OpenCV's default
        wide = width > cfg.step_wide_band * 2.0 * half_line + 2.0 * sigma
        need = np.flatnonzero(~ok | wide)
        if need.size:
            # the step's bright side must reach step_paint x paint (see _step_centres): a
            # profile with nothing that bright outward of its lane-side fifth is no step
            q = max(2, prof.shape[1] // 5)
            part = prof[need, q:] if outward > 0 else prof[need, :-q]
            top = np.fmax.reduce(part, axis=1) if has_nan else part.max(axis=1)
            need = need[top >= cfg.step_paint * paint]
        if need.size >= 3:  # the profiles the ridge does not explain (a run of 3 or more)
            s_centre, s_ok, s_contrast = _step_centres(prof[need], offs[need], cfg, outward,
                                                       half_line[need], paint, has_nan)
            use = need[s_ok]
            centre[use] = s_centre[s_ok]
            contrast[use] = s_contrast[s_ok]
            ok[use] = True
    return centre, ok, contrast


def _step_centres(prof: np.ndarray, offs: np.ndarray, cfg: LaneConfig, outward: int,
                  half_line: np.ndarray, paint: float = 255.0, has_nan: bool = True,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-sided marking model: going outward from the dark lane side, the line's lane-side
    edge is the first rise to a level that holds for a whole marking width (texture further
    out on a kerb does not matter); the edge is that rise's half-height crossing and the centre
    lies half a marking width (``half_line``, from the camera geometry) outward of it. Only this
    polarity (dark lane side) is accepted: the one a kerb outside the boundary gives. The
    bright side must be paint-bright (``cfg.step_paint`` of ``paint``, the frame's brightest
    markings): shadow edges, puddles and surface texture make steps too, at a fraction of it."""
    n_t, n_o = prof.shape
    p = prof if outward > 0 else prof[:, ::-1]   # lane side first, then outward
    pf = np.where(np.isnan(p), -np.inf, p) if has_nan else p
    step = offs[:, 1] - offs[:, 0]
    q = max(2, n_o // 5)
    lo = _nanmean(p[:, :q], has_nan)
    idx = np.arange(n_o)[None, :]
    c_lo, c_hi = n_o // 4, n_o - n_o // 4
    # coarse edge: the first sample from the lane side clearly above the lane side's level
    rise = pf >= (lo + cfg.step_contrast * cfg.ridge_min_contrast)[:, None]
    rise[:, :q] = False
    rise[:, c_hi:] = False
    j1 = np.where(rise.any(axis=1), np.argmax(rise, axis=1), n_o)
    wl = np.minimum(np.maximum(np.round(2.0 * half_line / step).astype(int), 1), n_o)
    j1w = j1 + wl
    band = (idx >= j1[:, None]) & (idx < j1w[:, None])
    if has_nan:
        fin = band & ~np.isnan(p)
        cnt = np.count_nonzero(fin, axis=1)
        tot = np.where(fin, p, 0.0).sum(axis=1)
    else:
        cnt = np.minimum(j1w, n_o) - np.minimum(j1, n_o)
        tot = np.where(band, p, 0.0).sum(axis=1)
    hi = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
    contrast = hi - lo
    half = lo + 0.5 * contrast
    # fine edge: the half-height crossing next to the coarse one
    near = (idx >= (j1 - 3)[:, None]) & (idx <= j1w[:, None])
    near[:, 0] = False
    near &= pf >= half[:, None]
    j = np.where(near.any(axis=1), np.argmax(near, axis=1), n_o)
    rows = np.arange(n_t)
    jc = np.minimum(np.maximum(j, 1), n_o - 1)
    a0, a1 = p[rows, jc - 1], p[rows, jc]
    xe = jc - 1 + np.minimum(np.maximum((half - a0) / (a1 - a0), 0.0), 1.0)
    ok = (j1 >= c_lo) & (j < n_o) & (cnt >= np.maximum(1, (wl + 1) // 2))
    ok &= np.isfinite(contrast) & (contrast >= cfg.step_contrast * cfg.ridge_min_contrast)
    ok &= hi >= cfg.step_paint * paint
    # no dip to the lane side's level across the marking width (a marking, not a spot)
    low_in = np.where(band, pf, np.inf).min(axis=1)
    ok &= low_in >= lo + 0.35 * contrast
    # nothing much brighter further out: a step beside a brighter ridge is a shading or
    # surface edge next to the marking, and the marking is that ridge
    beyond = np.where(idx >= j1w[:, None], pf, -np.inf).max(axis=1)
    ok &= beyond <= hi + 2.0 * contrast
    edge = offs[:, 0] + xe * step                       # offset in the oriented profile
    centre = (edge if outward > 0 else -edge) + outward * half_line
    ok &= np.isfinite(centre)
    return centre, ok, contrast


def _ridge_centres(prof: np.ndarray, offs: np.ndarray, cfg: LaneConfig, has_nan: bool = True,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per profile (two-sided ridge): centre offset, validity, contrast and width (px); centre
    and width are computed only for the profiles whose peak and background levels pass (the
    others are NaN)."""
    n_t, n_o = prof.shape
    q = max(2, n_o // 5)
    c_lo, c_hi = n_o // 4, n_o - n_o // 4
    nan = np.isnan(prof) if has_nan else None
    if nan is None:
        bg_l, bg_r = _nanmean(prof[:, :q], False), _nanmean(prof[:, -q:], False)
    else:
        bg_l, bg_r = _nanmean(prof[:, :q], True, nan[:, :q]), _nanmean(prof[:, -q:], True,
                                                                       nan[:, -q:])
    central = prof[:, c_lo:c_hi]
    if nan is not None:
        central = np.where(nan[:, c_lo:c_hi], -np.inf, central)
        # near the image border one side of a profile may be outside: use the side that is
        # there
        bg_l = np.where(np.isfinite(bg_l), bg_l, bg_r)
        bg_r = np.where(np.isfinite(bg_r), bg_r, bg_l)
    ip = np.argmax(central, axis=1) + c_lo
    peak = prof[np.arange(n_t), ip]
    bg = 0.5 * (bg_l + bg_r)
    half = 0.5 * (peak + bg)
    contrast = peak - np.maximum(bg_l, bg_r)
    # (NaN compares False: a NaN contrast fails here)
    ok = (contrast >= cfg.ridge_min_contrast) & (bg_l < half) & (bg_r < half)
    centre = np.full(n_t, np.nan)
    width = np.full(n_t, np.nan)
    cand = np.flatnonzero(ok)
    if not cand.size:
        return centre, ok, contrast, width
    # the half-height crossings nearest the peak on either side; the peak itself is above
    # half height on these profiles (both background levels are below it)
    pc, hc, ipc = prof[cand], half[cand], ip[cand]
    below = pc < hc[:, None]
    if nan is not None:
        below |= nan[cand]
    left_of = np.arange(n_o)[None, :] < ipc[:, None]
    bl, br = below & left_of, below & ~left_of
    jl = n_o - 1 - np.argmax(bl[:, ::-1], axis=1)
    jr = np.argmax(br, axis=1)
    good = bl.any(axis=1) & br.any(axis=1)
    rows = np.arange(cand.size)
    jl_c, jr_c = np.minimum(jl, n_o - 2), np.maximum(jr, 1)   # (argmax: 0 <= j < n_o)
    a0, a1 = pc[rows, jl_c], pc[rows, jl_c + 1]
    xl = jl_c + (hc - a0) / (a1 - a0)
    b0, b1 = pc[rows, jr_c - 1], pc[rows, jr_c]
    xr = jr_c - 1 + (b0 - hc) / (b0 - b1)
    oc = offs[cand]
    step = oc[:, 1] - oc[:, 0]
    cc = oc[:, 0] + 0.5 * (xl + xr) * step
    wc = (xr - xl) * step
    span = oc[:, -1] - oc[:, 0]
    ok[cand] = good & np.isfinite(cc) & (wc > 0) & (wc <= cfg.ridge_max_width * span)
    centre[cand] = cc
    width[cand] = wc
    return centre, ok, contrast, width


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


def _median(x: np.ndarray) -> float:
    """np.median of a 1-D float array (its generic wrappers cost more than the partition)."""
    n = x.size
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


def _robust_line(t: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares c = a + b t with outliers (3 sigma of the MAD) dropped; (coef, inliers)."""
    keep = np.ones(t.size, bool)
    coef = np.zeros(2)
    n_keep = t.size
    tk, ck = t, c
    for _ in range(4):
        if n_keep < 3:
            break
        coef = _polyfit(tk, ck, 1)
        a, b = float(coef[0]), float(coef[1])
        r = np.abs(c - (a + b * t))
        mad = _median(r[keep]) * 1.4826
        new = r <= max(3.0 * mad, 0.5)
        if np.array_equal(new, keep):
            break
        keep = new
        n_keep = int(np.count_nonzero(keep))
        tk, ck = t[keep], c[keep]
    return coef, keep


def _inside(p: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    return (p[:, 0] >= box[0]) & (p[:, 0] <= box[2]) & (p[:, 1] >= box[1]) & (p[:, 1] <= box[3])


def _pca(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, unit direction pointing up the image (dy < 0), and its normal (the principal axis
    of the 2x2 scatter matrix in closed form)."""
    m = p.mean(axis=0)
    q = p - m
    qx, qy = q[:, 0], q[:, 1]
    sxx, sxy, syy = float(qx @ qx), float(qx @ qy), float(qy @ qy)
    d = 0.5 * (sxx - syy)
    r = math.hypot(d, sxy)
    # eigenvector of the larger eigenvalue lam = (sxx + syy) / 2 + r, from the better
    # conditioned row of (S - lam I) v = 0
    vx, vy = (d + r, sxy) if d >= 0 else (sxy, r - d)
    nv = math.hypot(vx, vy)
    if nv == 0.0:
        vx, vy, nv = 1.0, 0.0, 1.0
    ux, uy = vx / nv, vy / nv
    if uy > 0:
        ux, uy = -ux, -uy
    return m, np.array([ux, uy]), np.array([-uy, ux])


CHUNK_PX = 24
NEAR_DISTURBED = 0.6  # the straight near part kept is under this share of the arc ...
FAR_START = 0.3       # ... then the part beyond this share of it is tested alone
MAX_PROFILES = 150  # profiles along one line (longer lines are sampled more sparsely)
MAX_CHUNKS = 30


def _extend_near(prep: Prepared, pts: np.ndarray, offs: Callable[[np.ndarray], np.ndarray],
                 excluded: list[tuple[float, float, float, float]], cfg: LaneConfig,
                 box: tuple[float, float, float, float], outward: int = 0,
                 half_line: Callable[[np.ndarray, float], np.ndarray] | None = None,
                 ) -> np.ndarray:
    """Follow the marking from its lowest measured centre towards the kart in short chunks,
    each along the local tangent, so the near part of a bend is found even when the Hough line
    was the tangent of its far part. ``pts`` is bottom first; so is the result."""
    cur = pts
    step = np.arange(1.0, CHUNK_PX + 1.0)
    u_prev: np.ndarray | None = None
    for _ in range(MAX_CHUNKS):
        arc = np.hypot(*(cur - cur[0]).T)
        base = cur[arc <= max(30.0, 2 * CHUNK_PX)]
        if len(base) < 6:
            base = cur[:6]
        if len(base) < 3:
            break
        _, u, nrm = _pca(base)
        if u_prev is not None and float(u @ u_prev) < 0.0:
            # the walk turned back (on a flat edge, a puddle's or an arrow's, the direction
            # pointing up flips with the edge's slight tilt): the next chunk retraces the
            # last one, and so on for all MAX_CHUNKS
            break
        u_prev = u
        pb = cur[0]
        pos = pb[None, :] - step[:, None] * u[None, :]
        inside = _inside(pos, box)
        if not inside.any():
            break
        ts = -step[inside]
        o2 = offs(pb[1] + ts * u[1])
        prof, has_nan = _profiles(prep, pb, u, nrm, ts, o2, excluded, cfg.ridge_smooth)
        hl = None if half_line is None else half_line(pb[1] + ts * u[1], float(u[1]))
        centre, ok, _ = _centres(prof, o2, cfg, outward, hl, prep.paint, has_nan)
        ok &= np.abs(centre) <= 0.5 * o2[:, -1]   # (NaN compares False)
        if ok.sum() < 0.3 * len(ts):
            break
        new = pb[None, :] + ts[ok, None] * u[None, :] + centre[ok, None] * nrm[None, :]
        cur = np.vstack([new[::-1], cur])
        if not inside.all():
            break
    return cur


def _straight_span(t: np.ndarray, c: np.ndarray, tol: float) -> float:
    """The span over which centres ``c`` (across the line) at ``t`` (along it) stay within
    ``tol`` of a straight line, from their parabola's second coefficient q: the best straight
    line misses a parabola by up to |q| L^2 / 6 over a span L. Only the part of q that the
    centres' noise cannot explain counts: var(q) is about 180 sigma^2 / (N span^4) for N
    centres spread evenly over the span."""
    span = float(t.max() - t.min()) if t.size else 0.0
    (a, b, q_u), t0, s = _polyfit_u(t, c, 2)
    u = (t - t0) / s
    res = c - (a + u * (b + q_u * u))
    n = max(len(t), 1)
    sigma = math.sqrt(max(0.0, float(res @ res) / n - (float(res.sum()) / n) ** 2))
    q_err = math.sqrt(180.0 / max(len(t), 1)) * sigma / max(span, 1.0) ** 2
    q = max(0.0, abs(q_u / (s * s)) - 2.0 * q_err)
    return math.sqrt(6.0 * tol / q) if q > 1e-12 else math.inf


def _near_straight(pts: np.ndarray, tol: float, min_len: float, far_straight: bool = False,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The near part (from ``pts[0]``) that a straight line fits within ``tol`` px: (inlier
    points, line point, direction up, normal) or None.

    For centres on a parabola with second coefficient q over a span L, the best straight line
    misses them by up to |q| L^2 / 6 (at the ends), so the span allowed by ``tol`` is
    sqrt(6 tol / |q|); the far end is trimmed to it, in the frame of the part kept (recomputed
    each round). Only the part of q that the centres' noise cannot explain counts."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    s_hi = float(arc[-1])
    for _ in range(8):
        sel = arc <= s_hi
        if sel.sum() < 6 or s_hi < min_len:
            return None
        m, u, nrm = _pca(pts[sel])
        q0 = pts[sel] - m
        t, c = q0 @ u, q0 @ nrm
        span = float(t.max() - t.min())
        allowed = _straight_span(t, c, tol)
        if span <= allowed * 1.02:
            break
        s_hi = max(min(allowed, 0.9 * span), 0.5 * span)
    p = pts[arc <= s_hi]
    if far_straight and s_hi < NEAR_DISTURBED * arc[-1]:
        # much of the line trimmed: a bend, or a disturbed near piece (a shadow across half
        # the line, worn paint) bending the parabola. A circular bend curves all along, so its
        # far part is no straighter than the whole; when the far part alone is straight, the
        # near piece is a local disturbance and the line through the far part is the boundary
        # (with the near centres that lie on it)
        far = arc >= FAR_START * arc[-1]
        if far.sum() >= 6:
            m, u, nrm = _pca(pts[far])
            q0 = pts - m
            t, c = q0 @ u, q0 @ nrm
            if _straight_span(t[far], c[far], tol) >= 1.02 * float(np.ptp(t[far])):
                coef, inl_far = _robust_line(t[far], c[far])
                r = c - (coef[0] + coef[1] * t)
                sigma = float(np.std(r[far][inl_far]))
                inl = np.abs(r) <= max(3.0 * sigma, 1.5 * tol)
                if inl.sum() >= 6:
                    p = pts[inl]
    m, u, nrm = _pca(p)
    q0 = p - m
    coef, inl = _robust_line(q0 @ u, q0 @ nrm)
    a, b = coef
    # rotate the frame onto the fitted line
    d = u + b * nrm
    d /= np.hypot(*d)
    origin = m + a * nrm
    return p[inl], origin, d, np.array([-d[1], d[0]])


def fit_marking(prep: Prepared, angle: float, x_ref: float, y_ref: float, cfg: LaneConfig,
                passes: int = 2, side: int = 0, refit_px: float = 0.0) -> MarkingFit | None:
    """The marking centre line near the coarse line, or None when no marking supports it
    (see :func:`_fit_marking`)."""
    with np.errstate(all="ignore"):  # NaN samples outside the ROI and flat profiles
        return _fit_marking(prep, angle, x_ref, y_ref, cfg, passes, side, refit_px)


def _fit_marking(prep: Prepared, angle: float, x_ref: float, y_ref: float, cfg: LaneConfig,
                 passes: int = 2, side: int = 0, refit_px: float = 0.0) -> MarkingFit | None:
    """The marking centre line near the coarse line, or None when no marking supports it.

    Pass 1 measures centres along the coarse line, follows the marking down to its near end
    and keeps the near part that is straight; pass 2 measures again along that line (profiles
    perpendicular to it, so the centres are unbiased) when it moved: by more than half a pixel
    at either end of the span measured, or, with ``refit_px`` > 0 (a line followed from the
    previous frame, which already lies along the marking), when the fitted segment's ends lie
    ``refit_px`` or more off the measured line."""
    w_img, h_img = prep.image_size
    roi_h = prep.marks.shape[0]
    box = (float(prep.x0), float(prep.y0), float(prep.x0 + prep.marks.shape[1] - 1),
           float(prep.y0 + roi_h - 1))
    excluded = [(fx0 * w_img, fy0 * h_img, fx1 * w_img, fy1 * h_img)
                for fx0, fy0, fx1, fy1 in cfg.exclude]
    hw = max(3.0, cfg.ridge_halfwidth * w_img)
    hw_max = max(hw, cfg.ridge_halfwidth_max * w_img)
    y_h = cfg.horizon * (h_img - 1)
    n_off = int(min(61, max(25, 2 * round(2 * hw_max) + 1)))
    unit = np.linspace(-1.0, 1.0, n_off)

    def offs(y: np.ndarray) -> np.ndarray:
        """Profile offsets at image rows ``y``: a marking's width grows in proportion to the
        distance below the horizon (flat ground), so does the window."""
        h = np.full(np.shape(y), hw) if cfg.ridge_per_row <= 0 else np.minimum(
            np.maximum(cfg.ridge_per_row * (np.asarray(y) - y_h), hw), hw_max)
        return h[:, None] * unit[None, :]

    # one-sided (step) model for a boundary whose side is known (+1 left, -1 right): the
    # profile normal points right of the line's upward direction, so away from the lane on
    # the right boundary and into it on the left one
    outward = -side if cfg.marking_width_cm > 0 else 0
    k_line = 0.5 * cfg.marking_width_cm / cfg.camera_height_cm

    def half_line(y: np.ndarray, dy: float) -> np.ndarray:
        """Half the marking's width across the line at rows ``y`` (flat ground: a ground width
        w appears w (y - y_horizon) / camera height px wide along the row; across a line at
        angle a from the vertical, cos(a) = |dy| of that)."""
        return k_line * np.maximum(np.asarray(y) - y_h, 1.0) * abs(dy)

    min_support = max(5, int(cfg.ridge_min_support * roi_h))
    min_len = max(4.0, cfg.min_length * roi_h)
    fit: MarkingFit | None = None
    seg = clip_line(angle, x_ref, y_ref, box)
    for k in range(passes):
        if seg is None:
            return fit
        p0 = np.array(seg[:2])
        p1 = np.array(seg[2:])
        length = float(np.hypot(*(p1 - p0)))
        if length < min_len:
            return fit
        d = (p1 - p0) / length
        n = np.array([-d[1], d[0]])
        ts = np.arange(0.0, length, max(1.0, length / MAX_PROFILES))
        o2 = offs(p0[1] + ts * d[1])
        prof, has_nan = _profiles(prep, p0, d, n, ts, o2, excluded, cfg.ridge_smooth)
        centre, ok, contrast = _centres(prof, o2, cfg, outward,
                                        half_line(p0[1] + ts * d[1], float(d[1])), prep.paint,
                                        has_nan)
        ok = _runs(ok, 3)
        if ok.sum() < min_support:
            return fit
        t, c = ts[ok], centre[ok]
        _, inl = _robust_line(t, c)
        t, c = t[inl], c[inl]
        if t.size < min_support:
            return fit
        pts = p0[None, :] + t[:, None] * d[None, :] + c[:, None] * n[None, :]
        if k == 0:
            pts = _extend_near(prep, pts, offs, excluded, cfg, box, outward, half_line)
        near = _near_straight(pts, cfg.straight_tol_px, min_len, cfg.far_straight)
        if near is None:
            return fit
        p, origin, dl, nl = near
        if len(p) < min_support:
            return fit
        q = p - origin
        tt, cc = q @ dl, q @ nl
        if tt.max() - tt.min() < min_len:
            return fit
        rms = float(np.sqrt(np.mean(cc ** 2)))
        if rms > cfg.ridge_max_rms:
            return fit
        pb = origin + tt.min() * dl
        pt = origin + tt.max() * dl
        if pb[1] < pt[1]:
            pb, pt = pt, pb
        fit = MarkingFit((float(pb[0]), float(pb[1]), float(pt[0]), float(pt[1])),
                         int(len(p)), rms, float(np.median(contrast[ok])))
        # pass 2 measures along the fitted line, a little beyond its ends
        ext = 0.1 * (tt.max() - tt.min()) + 2.0
        a0, a1 = origin + (tt.min() - ext) * dl, origin + (tt.max() + ext) * dl
        lo, hi = (a0, a1) if a0[1] >= a1[1] else (a1, a0)
        if float(np.hypot(*(lo - p0))) < 0.5 and float(np.hypot(*(hi - p1))) < 0.5:
            break
        if refit_px > 0 and max(abs(float((pb - p0) @ n)), abs(float((pt - p0) @ n))) < refit_px:
            break  # the fit lies along the measured line: its profiles were square to it
        new_angle = math.atan2(hi[0] - lo[0], lo[1] - hi[1])
        seg = clip_line(new_angle, float(lo[0] - (y_ref - lo[1]) * math.tan(new_angle)), y_ref,
                        (box[0], max(box[1], float(hi[1])), box[2], min(box[3], float(lo[1]))))
    return fit

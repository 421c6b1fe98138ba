"""Pre-processing of one camera image: crop to the region of interest first (everything after
that costs in proportion to the ROI), then a marking channel, CLAHE against shadows and glare,
Gaussian blur, dilation for weak edges, and Canny (seed study Part 2, Fig. 6)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from lanefollow.config import LaneConfig, Rect


def to_channel(image: np.ndarray, channel: str) -> np.ndarray:
    """An 8-bit image in which lane markings are bright.

    ``grey``: luminance. ``white``: the smallest of B, G, R, high only for white/grey paint, so
    a coloured surface (red tartan, green grass) drops out. ``red_minus_blue``: R - B, bright
    for orange/red tape on a white or grey floor. ``white_yellow``: the larger of luminance and
    2((R+G)/2 - B), so yellow paint (dark in grey on light asphalt) stands out like white.
    Colour-contrast channels for tape (issue 13): ``yellow`` 2((R+G)/2 - B), ``blue``
    2(B - (R+G)/2), ``green`` 2(G - (R+B)/2), each bright only for its hue on a grey or white
    floor; ``dark``: 255 - the largest of B, G, R, bright for dark (black, blue, red) tape on a
    light floor (the polarity flip of ``white``); ``dark_grey``: the luminance of the inverted
    image, bright for dark or coloured tape on a light floor and sharp where colour is not (a
    JPEG keeps luminance at full resolution, colour at half).
    """
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.dtype != np.uint8:
        image = np.clip(np.nan_to_num(image), 0, 255).astype(np.uint8)
    if image.ndim == 2:
        return cv2.bitwise_not(image) if channel == "dark_grey" else image
    img = image
    if img.shape[2] == 4:
        img = img[:, :, :3]
    if channel == "grey":
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if channel == "dark_grey":
        return cv2.cvtColor(cv2.bitwise_not(img), cv2.COLOR_BGR2GRAY)
    b, g, r = cv2.split(img)
    if channel == "white":
        return cv2.min(cv2.min(b, g), r)
    if channel == "red_minus_blue":
        return cv2.subtract(r, b)
    if channel == "dark":
        return cv2.bitwise_not(cv2.max(cv2.max(b, g), r))
    if channel in ("yellow", "blue", "green"):
        one, a, c = {"yellow": (b, r, g), "blue": (b, r, g), "green": (g, r, b)}[channel]
        mix = cv2.addWeighted(a, 0.5, c, 0.5, 0.0)
        diff = cv2.subtract(mix, one) if channel == "yellow" else cv2.subtract(one, mix)
        return cv2.add(diff, diff)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    yellow = cv2.subtract(cv2.addWeighted(r, 0.5, g, 0.5, 0.0), b)
    return cv2.max(grey, cv2.add(yellow, yellow))


@dataclass(frozen=True)
class Prepared:
    """The ROI of one image after pre-processing.

    ``marks`` is the smoothed marking channel of the ROI at full resolution (float32, for the
    sub-pixel fit), ``edges`` the Canny map (at ``scale`` of full resolution), ``y0`` the image row
    of the ROI's first row, ``x0`` its first column. ``edge_map`` is the Canny map or the function
    that makes it: :attr:`edges` runs it on first use only (a frame whose boundaries are followed
    from the previous frame needs no Hough lines, so no edges).
    """

    marks: np.ndarray
    edge_map: np.ndarray | Callable[[], np.ndarray]
    y0: int
    x0: int
    scale: float
    image_size: tuple[int, int]  # (width, height) of the full image
    paint: float = 255.0         # the brightest markings' level in ``marks`` (99th percentile)

    @property
    def edges(self) -> np.ndarray:
        e = self.__dict__.get("_edges")
        if e is None:
            m = self.edge_map
            e = m() if callable(m) else m
            object.__setattr__(self, "_edges", e)  # (a cache; the fields stay as they are)
        return e


def percentile_level(img: np.ndarray, pct: float) -> float:
    """The ``pct`` percentile of ``img`` from a subsample (every 3rd row and column)."""
    sub = img[::3, ::3].ravel()
    if sub.size == 0:
        return 0.0
    k = min(sub.size - 1, int(pct / 100.0 * (sub.size - 1)))
    return float(np.partition(sub, k)[k])


def stretch(img: np.ndarray, pct: float, hi: float | None = None) -> np.ndarray:
    """Scale so that the ``pct`` percentile (``hi`` when already known) maps to 255 (from a
    subsample; never amplifies more than 8x, so a frame of pure noise is not blown up into
    edges)."""
    if img.size == 0:
        return img
    if hi is None:
        hi = percentile_level(img, pct)
    gain = min(8.0, 255.0 / max(hi, 1.0))
    if abs(gain - 1.0) < 0.05:
        return img
    return cv2.convertScaleAbs(img, alpha=gain)


SPECULAR_LEVEL = 240      # a highlight's core is clipped: the largest of B, G, R at least this
SPECULAR_MAX_SIZE = 0.06  # ... its core spans at most this share of the image width ...
SPECULAR_MAX_ELONG = 4.0  # ... is at most this many times longer than wide (bounding box) ...
SPECULAR_MIN_FILL = 0.25  # ... and fills at least this share of it (a diagonal band does not)


def specular_mask(image: np.ndarray, width: int) -> np.ndarray | None:
    """255 over specular highlights (reflected ceiling lights on a glossy floor) of a BGR image,
    None when there are none: compact blobs whose core is clipped (the largest of B, G, R >=
    ``SPECULAR_LEVEL``), not a continuous band (tape or paint that clips stays: its core is long
    or thin), grown by the core's own size for the bloom around it."""
    if image.ndim != 3 or image.shape[2] < 3:
        return None
    img = image[:, :, :3]
    core = cv2.max(cv2.max(img[:, :, 0], img[:, :, 1]), img[:, :, 2]) >= SPECULAR_LEVEL
    if not core.any():
        return None
    n, lab, st, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=8)
    w, h, area = st[1:, 2].astype(float), st[1:, 3].astype(float), st[1:, 4].astype(float)
    big, small = np.maximum(w, h), np.minimum(w, h)
    spec = ((big <= max(2.0, SPECULAR_MAX_SIZE * width)) & (big <= SPECULAR_MAX_ELONG * small)
            & (area >= SPECULAR_MIN_FILL * w * h))
    if not spec.any():
        return None
    # a clipped core on tape or paint is part of a band: the region brighter than halfway from
    # the floor's median to the core level around it is long; around a reflected light it is
    # a blob too
    chan = cv2.min(cv2.min(img[:, :, 0], img[:, :, 1]), img[:, :, 2])
    mid = 0.5 * (percentile_level(chan, 50.0) + SPECULAR_LEVEL)
    m, rlab, rst, _ = cv2.connectedComponentsWithStats((chan >= mid).astype(np.uint8),
                                                       connectivity=8)
    ys, xs = st[1:, 1] + st[1:, 3] // 2, st[1:, 0] + st[1:, 2] // 2
    reg = rlab[ys, xs]
    rbig = np.maximum(rst[reg, 2], rst[reg, 3]).astype(float)
    rlen = np.hypot(rst[reg, 2], rst[reg, 3])
    band = (reg > 0) & (rbig > max(3.0 * SPECULAR_MAX_SIZE * width, 1.0)) & (
        rlen * rlen >= 5.0 * rst[reg, 4])
    spec &= ~band
    if not spec.any():
        return None
    lut = np.zeros(n, np.uint8)
    lut[1:][spec] = 255
    mask = lut[lab]
    r = int(np.clip(np.ceil(np.median(big[spec])), 1, max(1.0, 0.02 * width)))
    return cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))


def drop_speculars(chan: np.ndarray, image: np.ndarray, width: int) -> np.ndarray:
    """``chan`` (the marking channel of ``image``'s pixels) with specular highlights replaced by
    the channel's median level: a reflected light is neither marking nor an edge."""
    mask = specular_mask(image, width)
    if mask is None:
        return chan
    out = chan.copy()
    out[mask > 0] = np.uint8(percentile_level(chan, 50.0))
    return out


def roi_rows(height: int, cfg: LaneConfig) -> tuple[int, int]:
    y0 = int(round(cfg.roi_top * height))
    y1 = max(y0 + 2, int(round(cfg.roi_bottom * height)))
    return y0, min(y1, height)


def exclusion_mask(shape: tuple[int, int], rects: tuple[Rect, ...], width: int, height: int,
                   x0: int, y0: int, scale: float) -> np.ndarray | None:
    """255 where the (scaled) ROI may hold markings, 0 inside the excluded rectangles."""
    if not rects:
        return None
    mask = np.full(shape, 255, np.uint8)
    for fx0, fy0, fx1, fy1 in rects:
        a = int(np.floor((fx0 * width - x0) * scale))
        b = int(np.floor((fy0 * height - y0) * scale))
        c = int(np.ceil((fx1 * width - x0) * scale))
        d = int(np.ceil((fy1 * height - y0) * scale))
        mask[max(b, 0):max(d, 0), max(a, 0):max(c, 0)] = 0
    return mask


class Preprocessor:
    """Holds the CLAHE object and kernels so each frame only runs the OpenCV calls."""

    def __init__(self, cfg: LaneConfig, channel: str | None = None,
                 region: Rect | None = None) -> None:
        self.cfg = cfg
        self.channel = channel or cfg.channel
        self.region = region  # a sub-rectangle (fractions) instead of the ROI rows
        self.clahe = (cv2.createCLAHE(clipLimit=cfg.clahe_clip,
                                      tileGridSize=(cfg.clahe_tile, cfg.clahe_tile))
                      if cfg.clahe_clip > 0 else None)
        k = max(1, cfg.dilate_ksize)
        self.kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k > 1 else None
        b = cfg.blur_ksize
        self.blur = b + 1 - b % 2 if b > 1 else 0
        self.tophat_frac = cfg.tophat
        self._tophat_kernels: dict[int, np.ndarray] = {}

    def _tophat(self, chan: np.ndarray, width: int) -> np.ndarray:
        k = int(round(self.tophat_frac * width)) | 1
        if k < 3:
            return chan
        kern = self._tophat_kernels.get(k)
        if kern is None:
            kern = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
            self._tophat_kernels[k] = kern
        return cv2.morphologyEx(chan, cv2.MORPH_TOPHAT, kern)

    def crop_box(self, width: int, height: int) -> tuple[int, int, int, int]:
        if self.region is not None:
            fx0, fy0, fx1, fy1 = self.region
            x0, x1 = int(round(fx0 * width)), int(round(fx1 * width))
            y0, y1 = int(round(fy0 * height)), int(round(fy1 * height))
            return max(x0, 0), max(y0, 0), min(max(x1, x0 + 2), width), min(max(y1, y0 + 2), height)
        y0, y1 = roi_rows(height, self.cfg)
        return 0, y0, width, y1

    def run(self, image: np.ndarray) -> Prepared:
        h, w = image.shape[:2]
        x0, y0, x1, y1 = self.crop_box(w, h)
        chan = to_channel(image[y0:y1, x0:x1], self.channel)
        if self.cfg.specular:
            chan = drop_speculars(chan, image[y0:y1, x0:x1], w)
        if self.clahe is not None:
            chan = self.clahe.apply(chan)
        if self.blur:
            chan = cv2.GaussianBlur(chan, (self.blur, self.blur), 0)
        if self.tophat_frac > 0:
            chan = self._tophat(chan, w)
        marks = chan.astype(np.float32)
        scale = float(self.cfg.process_scale)
        paint = percentile_level(chan, 99.0)

        def edges() -> np.ndarray:
            small = chan
            if scale != 1.0:
                small = cv2.resize(chan, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            if self.cfg.normalize_pct > 0:
                small = stretch(small, self.cfg.normalize_pct,
                                paint if small is chan and self.cfg.normalize_pct == 99.0
                                else None)
            if self.kernel is not None:
                small = cv2.dilate(small, self.kernel)
            e = cv2.Canny(small, self.cfg.canny_low, self.cfg.canny_high)
            mask = exclusion_mask(e.shape, self.cfg.exclude, w, h, x0, y0, scale)
            return e if mask is None else cv2.bitwise_and(e, mask)

        return Prepared(marks=marks, edge_map=edges, y0=y0, x0=x0, scale=scale,
                        image_size=(w, h), paint=paint)

"""Nuisances: everything that makes a rendered frame less ideal, each settable and seeded.

World nuisances are baked into the world (the same on every lap): hard shadows cast by poles and
walls, worn or weak boundary lines, tyre marks, curbs. Frame nuisances are applied per frame with
a generator seeded by (seed, frame, camera): sun glare, exposure changes, sensor noise, motion
blur. Camera vibration (the small kart's suspension shaking the camera) changes the camera POSE,
so it is part of the ground truth, not an image effect.

Presets: ``none`` (ideal images), ``default`` (mild, realistic), ``harsh``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from vo.errors import VOError


@dataclass(frozen=True)
class Nuisances:
    shadows: float = 0.45        # darkening inside hard shadows (0 = none)
    sun_elevation_deg: float = 30.0
    sun_azimuth_deg: float = 150.0   # ENU azimuth, counter-clockwise from east
    worn_lines: float = 0.25     # 0 = fresh paint, 1 = heavily worn
    weak_lines: float = 0.0      # 0 = full contrast, 1 = invisible
    tyre_marks: float = 1.0      # density multiplier
    curbs: bool = True
    glare: float = 0.4           # strength of veiling glare / flare towards the sun
    exposure: float = 0.10       # amplitude of slow exposure changes (fraction)
    noise: float = 2.0           # sensor noise sigma (grey levels)
    motion_blur: float = 0.0     # exposure time (s) for motion blur; 0 = none
    vibration: float = 1.0       # vibration amplitude multiplier (0 = rigid camera)

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS = {
    "none": Nuisances(shadows=0.0, worn_lines=0.0, tyre_marks=0.0, curbs=False, glare=0.0,
                      exposure=0.0, noise=0.0, motion_blur=0.0, vibration=0.0),
    "default": Nuisances(),
    "harsh": Nuisances(shadows=0.6, sun_elevation_deg=14.0, worn_lines=0.6, weak_lines=0.3,
                       tyre_marks=2.5, glare=1.0, exposure=0.3, noise=5.0, motion_blur=0.008,
                       vibration=2.0),
}


def nuisance_preset(name: str | Nuisances, **overrides: float) -> Nuisances:
    if isinstance(name, Nuisances):
        base = name
    elif name in PRESETS:
        base = PRESETS[name]
    else:
        raise VOError(f"unknown nuisance preset {name!r}; known: {', '.join(PRESETS)}")
    bad = [k for k in overrides if k not in Nuisances.__dataclass_fields__]
    if bad:
        raise VOError(f"unknown nuisance setting(s): {', '.join(bad)}")
    return replace(base, **overrides)


def sun_direction(n: Nuisances) -> np.ndarray:
    """Unit vector (world ENU) pointing towards the sun."""
    el, az = np.radians(n.sun_elevation_deg), np.radians(n.sun_azimuth_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


# ---- vibration (pose) -------------------------------------------------------------------------

def vibration(n_frames: int, fps: float, speed: float, seed: int, amplitude: float,
              height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pitch_rad, roll_rad, heave_m) per frame: sums of seeded sinusoids whose frequencies
    scale with speed (suspension excited by the surface), amplitude ~0.4° / 0.3° / 2 mm for the
    1:8 kart (scaled down for a taller, heavier rig)."""
    if amplitude <= 0 or n_frames == 0:
        z = np.zeros(n_frames)
        return z, z.copy(), z.copy()
    rng = np.random.default_rng([seed, 7001])
    t = np.arange(n_frames) / fps
    scale = amplitude * min(1.0, 0.19 / max(height, 1e-3)) ** 0.5 * min(1.5, speed / 2.0 + 0.25)
    out = []
    for amp in (np.radians(0.4), np.radians(0.3), 0.002):
        sig = np.zeros(n_frames)
        for _ in range(4):
            f = rng.uniform(0.7, 6.0)
            sig += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
        sig /= max(np.abs(sig).max(), 1e-9)
        out.append(sig * amp * scale)
    return out[0], out[1], out[2]


# ---- per-frame image effects ------------------------------------------------------------------

class FrameEffects:
    """Applies glare, exposure, motion blur and noise to a rendered frame (8-bit OpenCV ops)."""

    PAD = 16  # noise bank margin: each frame takes a seeded random crop

    def __init__(self, n: Nuisances, seed: int, width: int, height: int, cam_index: int,
                 fps: float = 30.0) -> None:
        self.n = n
        self.fps = float(fps)
        self.seed = seed
        self.cam_index = cam_index
        self.w, self.h = width, height
        rng = np.random.default_rng([seed, 9100, cam_index])
        self._noise = None
        if n.noise > 0:
            g = rng.normal(0.0, n.noise, (height + self.PAD, width + self.PAD, 3))
            self._noise = (np.clip(g, 0, 255).astype(np.uint8),
                           np.clip(-g, 0, 255).astype(np.uint8))
        # slow exposure drift: a few seeded sinusoids of the frame time
        self._exp_f = rng.uniform(0.02, 0.08, 3)
        self._exp_p = rng.uniform(0, 2 * np.pi, 3)
        self._lut = np.arange(256, dtype=np.float32)
        self._sprite = None
        if n.glare > 0:  # a veiling-glare blob, 3x the image, centred; cropped at the sun
            sig = 0.35 * max(width, height)
            yy, xx = np.mgrid[0:3 * height, 0:3 * width].astype(np.float32)
            d2 = ((xx - 1.5 * width) ** 2 + (yy - 1.5 * height) ** 2) / (2 * sig * sig)
            blob = np.clip(255.0 * np.exp(-d2), 0, 255).astype(np.uint8)
            self._sprite = cv2.merge([blob, blob, blob])

    def apply(self, img: np.ndarray, frame: int, sun_px: tuple[float, float, float] | None,
              blur_px: float) -> np.ndarray:
        n = self.n
        h, w = img.shape[:2]
        if n.motion_blur > 0 and blur_px >= 1.5:
            k = int(min(15, round(blur_px))) | 1
            img = cv2.blur(img, (1, k))  # ground and walls stream mostly vertically/radially
        gain = 1.0
        if n.exposure > 0:
            t = frame / self.fps
            gain += n.exposure * float(np.mean(np.sin(2 * np.pi * self._exp_f * t + self._exp_p)))
        if self._sprite is not None and sun_px is not None and (w, h) == (self.w, self.h):
            u, v, cosang = sun_px  # sun position in pixels (may be outside) and facing cosine
            if cosang > 0.3:
                strength = n.glare * (cosang - 0.3) / 0.7
                gain *= 1.0 - 0.25 * strength  # auto-exposure darkens when facing the sun
                x0 = int(np.clip(round(1.5 * w - u), 0, 2 * w))
                y0 = int(np.clip(round(1.5 * h - v), 0, 2 * h))
                crop = self._sprite[y0:y0 + h, x0:x0 + w]
                img = cv2.addWeighted(img, 1.0, crop, 0.55 * strength, 0.0)
        if abs(gain - 1.0) > 1e-4:
            lut = np.clip(self._lut * gain, 0, 255).astype(np.uint8)
            img = cv2.LUT(img, lut)
        if self._noise is not None and (w, h) == (self.w, self.h):
            r = np.random.default_rng([self.seed, 9200, self.cam_index, frame])
            oy, ox = (int(v) for v in r.integers(0, self.PAD, 2))
            pos, neg = self._noise
            img = cv2.subtract(cv2.add(img, pos[oy:oy + h, ox:ox + w]), neg[oy:oy + h, ox:ox + w])
        return img

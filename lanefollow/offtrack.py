"""Off-track avoidance with the two downward side cameras (seed study Part 1 IV-B4, Part 2 V-4).

Each side camera has a region of search (ROS) in which a boundary appears only when the kart is
near it. Only the ROS is processed. A marking found there gives a steer away from it that grows
with its closeness: 0 where the line enters the ROS on its outer side, 1 at its inner side (the
side nearest the kart). The left camera gives S_Right (>= 0), the right camera S_Left (<= 0);
both are 0 when no line is seen.

Where a camera looks sideways the boundary runs across the image and closeness is measured
vertically (inner side ``bottom``); the ROS is then transposed so the same line machinery (which
expects lines closer to vertical than horizontal) applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from lanefollow.boundaries import check_image
from lanefollow.config import LaneConfig
from lanefollow.lines import Segment, hough_candidates, segment_x_at
from lanefollow.preprocess import Preprocessor, specular_mask
from lanefollow.ridge import fit_marking

MAX_FITS = 2


def _fill_speculars(crop: np.ndarray, width: int) -> np.ndarray:
    """``crop`` (BGR) with its specular highlights (``preprocess.specular_mask`` sized by the
    whole image's ``width``) set to the crop's median colour: neither marking nor edge in any
    channel."""
    mask = specular_mask(crop, width)
    if mask is None:
        return crop
    out = crop.copy()
    out[mask > 0] = np.median(crop.reshape(-1, crop.shape[2]), axis=0).astype(crop.dtype)
    return out


@dataclass(frozen=True)
class SideReading:
    value: float                  # S_Right (left camera, >= 0) or S_Left (right camera, <= 0)
    closeness: float              # 0..1, 0 when no line
    line: Segment | None          # in the side camera's image
    reason: str


class OffTrackDetector:
    """One side camera: ``camera`` is "left" (gives S_Right) or "right" (gives S_Left)."""

    def __init__(self, cfg: LaneConfig, camera: str) -> None:
        if camera not in ("left", "right"):
            raise ValueError("camera must be 'left' or 'right'")
        self.camera = camera
        self.ros = cfg.ros_left if camera == "left" else cfg.ros_right
        inner = cfg.ros_inner_left if camera == "left" else cfg.ros_inner_right
        self.transposed = inner in ("top", "bottom")
        # after the transpose, the ROS's bottom is its right side and its top its left side
        self.inner = {"top": "left", "bottom": "right"}.get(inner, inner)
        channel = cfg.side_channel
        if camera == "right" and cfg.side_channel_right:
            channel = cfg.side_channel_right
        self.channel = channel
        # the specular cut of the centre camera (compact clipped blobs: reflected ceiling lights
        # on a glossy floor), sized by the side image's width, not the region of search's: a
        # row of reflections beside the car otherwise makes a Hough line (issue 13). Not on the
        # channels the adaptive default runs without it (reflections are dark there).
        from lanefollow.adaptive import NO_SPECULAR

        self.specular = cfg.specular and channel not in NO_SPECULAR
        self.cfg = replace(cfg, channel=channel, exclude=(), tophat=cfg.side_tophat,
                           angle_narrow=(0.0, 45.0), angle_max=(0.0, 45.0),
                           vertical_band_deg=0.0, vp_band=(-9.0, 9.0), roi_top=0.0,
                           roi_bottom=1.0, ridge_min_support=0.15, min_length=0.25,
                           ridge_per_row=0.0, ridge_halfwidth=cfg.side_ridge_halfwidth,
                           hough_votes=cfg.side_hough_votes, blur_ksize=cfg.side_blur_ksize,
                           canny_low=cfg.side_canny[0], canny_high=cfg.side_canny[1],
                           clahe_clip=cfg.side_clahe_clip, specular=False)
        self.pre = Preprocessor(self.cfg, channel=channel)
        self.gain = cfg.offtrack_gain
        self.sign = 1.0 if camera == "left" else -1.0

    def read(self, image: np.ndarray | None) -> SideReading:
        bad = check_image(image)
        if bad:
            return SideReading(0.0, 0.0, None, bad)
        assert image is not None
        h, w = image.shape[:2]
        fx0, fy0, fx1, fy1 = self.ros
        x0, y0 = int(round(fx0 * w)), int(round(fy0 * h))
        x1, y1 = max(x0 + 16, int(round(fx1 * w))), max(y0 + 16, int(round(fy1 * h)))
        crop = image[y0:min(y1, h), x0:min(x1, w)]
        if crop.shape[0] < 16 or crop.shape[1] < 16:
            return SideReading(0.0, 0.0, None, "region of search outside the image")
        if self.specular:
            crop = _fill_speculars(crop, w)
        img = cv2.transpose(crop) if self.transposed else crop  # only the ROS is processed
        prep = self.pre.run(img)
        cands = hough_candidates(prep, self.cfg)
        if len(cands) == 0:
            return SideReading(0.0, 0.0, None, "no line in the region of search")
        ih, iw = img.shape[:2]
        y_mid = 0.5 * (ih - 1)
        best: tuple[float, Segment] | None = None
        for i in np.argsort(-cands.weight, kind="stable")[:MAX_FITS]:
            fit = fit_marking(prep, float(cands.angle[i]), float(cands.x_ref[i]), cands.y_ref,
                              self.cfg)
            if fit is None or fit.contrast < self.cfg.step_paint * prep.paint:
                # dull: a ridge of ground between dark patches, a shadow or puddle edge, not
                # paint (the rule of the border-piece search); a boundary in the region of
                # search is its brightest thing
                continue
            x = segment_x_at(fit.segment, y_mid)
            if not math.isfinite(x):
                continue
            c = x / max(iw - 1.0, 1.0)
            c = c if self.inner == "right" else 1.0 - c
            c = min(1.0, max(0.0, c))
            if best is None or c > best[0]:
                best = (c, fit.segment)
        if best is None:
            return SideReading(0.0, 0.0, None, "no marking in the region of search")
        c, (a, b, p, q) = best
        seg = ((x0 + b, y0 + a, x0 + q, y0 + p) if self.transposed
               else (x0 + a, y0 + b, x0 + p, y0 + q))
        value = self.sign * min(1.0, self.gain * c)
        return SideReading(value, c, seg, f"boundary in the {self.camera} camera, closeness "
                                          f"{c:.2f}")

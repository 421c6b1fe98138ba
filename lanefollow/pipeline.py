"""One control decision from the three cameras: detect -> track -> steer -> off-track -> fuse.

Bad input never raises here: a missing camera (``None``), a black or saturated frame or a frame
of the wrong size gives a defined "no boundary" result, and the fusion's hold-then-stop rule
decides what the kart does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lanefollow.boundaries import LaneBoundaries, LaneDetector, check_image
from lanefollow.config import LaneConfig
from lanefollow.fusion import Fusion
from lanefollow.kalman import BoundaryTracker
from lanefollow.offtrack import OffTrackDetector, SideReading
from lanefollow.steer import SteerCommand, SteerEstimator

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Decision:
    detected: LaneBoundaries      # this frame's detection (what the evaluation scores)
    tracked: LaneBoundaries       # after the Kalman filter (what the steer uses)
    centre_steer: float | None
    left: SideReading
    right: SideReading
    command: SteerCommand


_NO_SIDE = SideReading(0.0, 0.0, None, "no side camera")


class LanePipeline:
    def __init__(self, cfg: LaneConfig, camera: object | None = None, track: bool = True) -> None:
        self.detector = LaneDetector(cfg)
        self.camera = camera
        self._track = track
        self._build(cfg)
        self.prior: LaneBoundaries | None = None

    def _build(self, cfg: LaneConfig) -> None:
        self.cfg = cfg
        self.tracker = BoundaryTracker(cfg) if self._track else None
        self.steer = SteerEstimator(cfg, self.camera)
        self.side = {"left": OffTrackDetector(cfg, "left"),
                     "right": OffTrackDetector(cfg, "right")}
        self.fusion = Fusion(cfg)

    def adaptation(self) -> object | None:
        """What the adaptive default chose (``lanefollow.adaptive.Adaptation``), or None."""
        a = self.detector.adaptive
        return None if a is None else a.adaptation()

    def _centre(self, image: np.ndarray | None) -> LaneBoundaries:
        bad = check_image(image)
        if not bad and self.cfg.check_size and image is not None and (
                image.shape[1], image.shape[0]) != (self.cfg.width, self.cfg.height):
            bad = (f"wrong frame size {image.shape[1]}x{image.shape[0]}, expected "
                   f"{self.cfg.width}x{self.cfg.height}")
        if bad:
            return LaneBoundaries(None, None, 0.0, bad)
        try:
            return self.detector.detect(image, self.prior)
        except Exception as e:  # the loop must go on; log it and treat as no boundary
            log.exception("lane detection failed")
            return LaneBoundaries(None, None, 0.0, f"detector error: {e}")

    def _side(self, name: str, image: np.ndarray | None, use: bool) -> SideReading:
        if not use:
            return _NO_SIDE
        try:
            return self.side[name].read(image)
        except Exception as e:
            log.exception("off-track detection failed")
            return SideReading(0.0, 0.0, None, f"off-track error: {e}")

    def decide(self, centre: np.ndarray | None, left: np.ndarray | None = None,
               right: np.ndarray | None = None, sides: bool = True) -> Decision:
        det = self._centre(centre)
        a = self.detector.adaptive
        if a is not None and a.cfg is not None and a.cfg is not self.cfg:
            # the adaptive default resolved its settings from the first frame: steer, track,
            # off-track and fusion follow them
            self._build(a.cfg)
        w, h = self.cfg.width, self.cfg.height
        if (not self.cfg.check_size and isinstance(centre, np.ndarray) and centre.ndim >= 2
                and not check_image(centre)):
            h, w = centre.shape[:2]
        tracked = self.tracker.update(det, w, h) if self.tracker is not None else det
        self.prior = tracked if tracked.count else None
        value, why = self.steer(tracked, w, h)
        sl = self._side("left", left, sides and left is not None)
        sr = self._side("right", right, sides and right is not None)
        cmd = self.fusion(value, why, s_left=sr.value, s_right=sl.value)
        return Decision(det, tracked, value, sl, sr, cmd)

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from lanefollow.boundaries import LaneBoundaries
from lanefollow.config import load_config
from lanefollow.fusion import Fusion, side_priority
from lanefollow.geometry import clip_to_image, lane_lines
from lanefollow.kalman import BoundaryTracker
from lanefollow.offtrack import OffTrackDetector

CFG = load_config("kart")


def test_side_priorities():
    assert side_priority(0.0, 0.0, "right") is None
    assert side_priority(-0.4, 0.0, "right")[0] == -0.4
    assert side_priority(0.0, 0.6, "right")[0] == 0.6
    assert side_priority(-0.9, 0.2, "right")[0] == 0.2      # the seed's rule: S_Right wins
    assert side_priority(-0.9, 0.2, "left")[0] == -0.9
    assert side_priority(-0.9, 0.2, "larger")[0] == -0.9
    assert side_priority(-0.9, 0.2, "cancel")[0] == pytest.approx(-0.7)
    f = Fusion(CFG)
    c = f(0.1, "centre says", s_left=0.0, s_right=0.5)
    assert (c.steer, c.source) == (0.5, "offtrack-left") and c.throttle == CFG.throttle_turn
    c = f(0.05, "centre says")
    assert (c.steer, c.source, c.reason) == (0.05, "centre", "centre says")
    assert c.throttle == CFG.throttle_straight
    assert f(0.6, "turn").throttle == CFG.throttle_turn        # slower in turns


def test_kalman_bridges_dropped_frames_and_gives_up():
    W, H = CFG.width, CFG.height
    tr = BoundaryTracker(CFG)
    segs = [[clip_to_image(s, W, H, 250) for s in lane_lines(CFG, off)]
            for off in np.linspace(0, 10, 30)]
    for left, right in segs[:20]:
        out = tr.update(LaneBoundaries(left, right), W, H)
    assert out.left is not None
    for k, (left, _) in enumerate(segs[20:20 + CFG.kalman_bridge]):
        out = tr.update(LaneBoundaries(left, None), W, H)  # right lost
        assert out.right is not None and "bridged" in out.reason
        truth = segs[20 + k][1]
        from lanefollow.evaluate import mapd

        assert mapd(truth, out.right) < (1.5 if k < 3 else 4.0)  # drift: velocity damped
    out = tr.update(LaneBoundaries(segs[-1][0], None), W, H)
    assert out.right is None and "lost" in out.reason


def _side_image(row: float, tilt: float = 0.1) -> np.ndarray:
    img = np.full((240, 424, 3), (70, 70, 160), np.uint8)  # red-ish surface (BGR)
    p1 = (0, int(round((row - tilt * 212) * 16)))
    p2 = (423 * 16, int(round((row + tilt * 212) * 16)))
    cv2.line(img, p1, p2, (230, 230, 230), 14, cv2.LINE_AA, shift=4)
    return img


def test_offtrack_closeness_grows_as_the_line_comes_down():
    det = OffTrackDetector(CFG, "left")
    far = det.read(_side_image(60))       # kart on the lane centre: line above the ROS
    assert far.value == 0.0 and far.line is None
    vals = [det.read(_side_image(r)).value for r in (130, 170, 215)]
    assert 0 < vals[0] < vals[1] < vals[2] <= 1.0
    right = OffTrackDetector(CFG, "right").read(_side_image(170))
    assert right.value == pytest.approx(-vals[1], abs=0.05)  # S_Left is negative
    assert OffTrackDetector(CFG, "left").read(None).value == 0.0


def _glossy_side(tape: tuple[int, int, int] | None, row: float = 90.0) -> np.ndarray:
    """A 160x120 side view of a glossy grey floor with a row of reflected ceiling lights (small
    clipped discs) across the region of search and, optionally, a tape of colour ``tape``."""
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(150, 6, (120, 160, 3)), 0, 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (3, 3), 0)
    if tape is not None:
        cv2.line(img, (0, int(row - 8)), (159, int(row + 8)), tape, 5, cv2.LINE_AA)
    for k in range(8):                        # reflections: a chain of blobs, like a tape
        cv2.circle(img, (10 + 20 * k, 72 + k), 3, (255, 255, 255), -1, cv2.LINE_AA)
    return img


def test_side_camera_drops_reflections_and_reads_the_run_channel():
    """Issue 13: the side cameras took a chain of ceiling-light reflections for a boundary and
    never saw dark tape (white channel only). With the specular cut on (the ``wide`` profile's
    ``specular``) the chain is no line; with the channel the adaptive default chose (``dark``)
    dark tape is seen; the right camera can read its own channel. The paint-brightness test
    of a side fit (``step_paint``) rejects the chain too: without either, it is a boundary."""
    wide = replace(load_config("wide"), width=160, height=120)
    assert wide.specular
    blobs = _glossy_side(None)
    bare = replace(wide, specular=False, step_paint=0.0)
    assert OffTrackDetector(bare, "left").read(blobs).value > 0
    assert OffTrackDetector(replace(wide, specular=False), "left").read(blobs).value == 0.0
    assert OffTrackDetector(replace(wide, step_paint=0.0), "left").read(blobs).value == 0.0
    assert OffTrackDetector(wide, "left").read(blobs).value == 0.0
    dark = _glossy_side((40, 40, 40))
    assert OffTrackDetector(wide, "left").read(dark).value == 0.0     # white: not seen
    got = OffTrackDetector(replace(wide, side_channel="dark"), "left").read(dark)
    assert got.value > 0 and got.line is not None
    right = OffTrackDetector(replace(wide, side_channel_right="dark"), "right")
    assert right.channel == "dark" and right.read(dark).value < 0
    assert OffTrackDetector(wide, "right").channel == "white"

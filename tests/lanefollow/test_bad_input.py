"""Bad frames give a defined "no boundary" result, never an exception in the loop."""

from __future__ import annotations

import numpy as np
import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.fusion import Fusion
from lanefollow.pipeline import LanePipeline

CFG = load_config("kart")
BAD = {
    "none": None,
    "black": np.zeros((480, 848, 3), np.uint8),
    "saturated": np.full((480, 848, 3), 255, np.uint8),
    "wrong size": np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8),
    "tiny": np.zeros((4, 4, 3), np.uint8),
    "nan float": np.full((480, 848, 3), np.nan, np.float32),
    "grey 2-D": np.full((480, 848), 128, np.uint8),
    "4 channels": np.zeros((480, 848, 4), np.uint8),
    "1-D": np.zeros(10, np.uint8),
    "noise": np.random.default_rng(1).integers(0, 255, (480, 848, 3), dtype=np.uint8),
}


@pytest.mark.parametrize("name", list(BAD))
def test_detector_and_pipeline_never_raise(name):
    img = BAD[name]
    b = LaneDetector(CFG).detect(img)
    if name != "noise":
        assert b.left is None and b.right is None and b.reason
    pipe = LanePipeline(CFG)
    for _ in range(CFG.hold_frames + 2):
        d = pipe.decide(img, img, None)
        assert d.detected.count == 0 or name == "noise"
        assert -1.0 <= d.command.steer <= 1.0 and 0.0 <= d.command.throttle <= 1.0
        assert d.command.source in {"centre", "offtrack-left", "offtrack-right", "hold", "stop"}
        assert d.right.value == 0.0 and d.right.reason == "no side camera"
    if name not in ("noise",):
        assert d.command.source == "stop" and d.command.throttle == 0.0


def test_wrong_size_reason_and_hold_then_stop():
    pipe = LanePipeline(CFG)
    d = pipe.decide(BAD["wrong size"])
    assert "wrong frame size" in d.detected.reason
    f = Fusion(CFG)
    assert f(0.3, "ok").source == "centre"
    held = [f(None, "lost") for _ in range(CFG.hold_frames)]
    assert all(c.source == "hold" and c.steer == 0.3 for c in held)
    assert f(None, "lost").source == "stop"

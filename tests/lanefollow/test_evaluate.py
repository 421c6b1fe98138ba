from __future__ import annotations

import math

import pytest

from lanefollow.config import load_config
from lanefollow.evaluate import (
    evaluate,
    ideal_steer,
    lateral_deviation_cm,
    mapd,
)
from lanefollow.geometry import lane_lines


def test_mapd_basics():
    g = (100.0, 400.0, 200.0, 200.0)
    assert mapd(g, g) == pytest.approx(0.0)
    # a parallel line 3 px away (perpendicular), of another length: MAPD 3
    n = (200.0 / math.hypot(100, 200), 100.0 / math.hypot(100, 200))
    d = (g[0] + 3 * n[0], g[1] + 3 * n[1], 150 + 3 * n[0], 300 + 3 * n[1])
    assert mapd(g, d) == pytest.approx(3.0, abs=1e-6)
    assert mapd(g, d) == pytest.approx(mapd(d, g))


def test_confusion_cells_and_scores():
    seg = [10.0, 100.0, 50.0, 20.0]
    far = [60.0, 100.0, 100.0, 20.0]
    labels = [
        {"file": "a", "left": seg, "right": None},      # TP (right TN)
        {"file": "b", "left": seg, "right": None},      # FN: missed
        {"file": "c", "left": seg, "right": None},      # FN: detected far off (seed's rule)
        {"file": "d", "left": None, "right": None},     # TN
        {"file": "e", "left": None, "right": None},     # FP: a line in a negative
    ]
    dets = {"a": {"left": seg, "right": None}, "b": {"left": None, "right": None},
            "c": {"left": far, "right": None}, "d": {"left": None, "right": None},
            "e": {"left": None, "right": seg}}
    r = evaluate(labels, dets, threshold=2.0)
    c = r.images
    assert (c.tp, c.fn, c.tn, c.fp) == (1, 2, 1, 1)
    assert c.precision == pytest.approx(0.5) and c.recall == pytest.approx(1 / 3)
    assert c.f1 == pytest.approx(2 * 0.5 * (1 / 3) / (0.5 + 1 / 3))
    assert r.mapd["left"] == [pytest.approx(0.0)] and r.mapd["right"] == []


def test_lateral_deviation_exact_geometry():
    cfg = load_config("kart")
    for off in (-30.0, 0.0, 15.0):
        left, right = lane_lines(cfg, off)
        dev = lateral_deviation_cm(left, right, cfg.width, cfg.height, cfg.lane_width_cm)
        assert dev == pytest.approx(off, abs=1e-6)
    assert lateral_deviation_cm(left, None, 848, 480, 120.0) is None


def test_ideal_steer_sign_and_value():
    s = ideal_steer([0.0, 0.1, -0.1], 0.5, 25.0)  # lateral.csv: + = bends right
    assert s[0] == 0.0 and s[1] > 0 > s[2]
    assert s[1] == pytest.approx(math.degrees(math.asin(0.05)) / 25.0)

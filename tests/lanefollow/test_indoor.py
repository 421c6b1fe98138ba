"""Indoor rendered RC-track scenes (vo.sim.indoor, issue 13): the renderer's ground truth, and
the adaptive default measured on scenes whose seeds were not used while developing it (seeds
0-2 were; the test uses 100)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import evaluate
from vo.sim.indoor import STYLES, IndoorScene, stadium


def test_stadium_is_closed_and_evenly_sampled():
    p = stadium(3.0, 1.0, 0.01)
    d = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    assert abs(d.sum() - (6.0 + 2 * math.pi)) < 0.02
    assert d.max() < 0.012


def test_labels_follow_the_projected_tape_on_a_straight():
    """On a straight the tape projects to a straight line: the label (grown within 0.5 px of
    the chord) spans the whole visible straight, and the rendered tape is centred on it."""
    sc = IndoorScene("dark_tape", seed=3)
    x, y, yaw = sc.pose_at(0.2, 0.0, 0.0)         # start of the bottom straight
    lab = sc.labels(x, y, yaw)
    img = sc.render(x, y, yaw, jpeg=0)
    assert lab["left"] is not None and lab["right"] is not None
    for side in ("left", "right"):
        x1, y1, x2, y2 = lab[side]
        assert y1 - y2 > 15                          # reaches well up the image
        # tape centre on the label at the middle row: darkest column near the label's x
        ym = int(round(0.5 * (y1 + y2)))
        xm = x1 + (ym - y1) * (x2 - x1) / (y2 - y1)
        row = img[ym, :, :].min(axis=1).astype(float)
        a, b = int(xm) - 6, int(xm) + 7
        k = a + int(np.argmin(row[a:b]))
        assert abs(k - xm) <= 1.5


def test_reflections_are_compact_bright_blobs_on_the_floor():
    sc = IndoorScene("white_granite", seed=4)
    img = sc.render(*sc.pose_at(1.0), jpeg=0)
    floor = img[70:, :, :].max(axis=2)
    assert (floor >= 250).sum() >= 20               # clipped reflection cores exist


HELD_OUT_SEEDS = (100, 101, 102, 103, 104)


@pytest.mark.slow
def test_adaptive_default_on_unseen_indoor_scenes():
    """The adaptive default (no preset named) on the seven styles (white tape on granite, blue,
    green, red, yellow and dark tape on a light floor, a printed road mat), seeds 100-104 (never
    used while developing: seeds 0-9 were), 12 views each, pooled. Measured (deterministic
    renders and detector): per seed F1 0.809 0.800 0.943 0.943 0.865 (std 0.070, so the pooled
    figure's standard error ~0.031), pooled F1 0.876, precision 0.982 (6 FP), recall 0.79.
    Before the luminance channel and the fill of adaptive.FILL_AGREE: pooled 0.863 (per seed
    0.800 0.841 0.916 0.909 0.841); on the development seeds 3-9 the same change gave 0.879 ->
    0.938, so most of its gain there did not carry over. The issue's target F1 >= 0.95 is NOT
    met: flat far tape in bends and the road mat's yellow centre dashes are missed (road mat
    F1 0.29-0.59 per seed)."""
    labels, dets = [], {}
    for seed in HELD_OUT_SEEDS:
        for style in STYLES:
            sc = IndoorScene(style, seed=seed)
            rng = np.random.default_rng(seed + 1)
            det = LaneDetector(load_config("auto"))
            n, length = 12, sc.length()
            for i in range(n):
                x, y, yaw = sc.pose_at((i + rng.uniform(0, 1)) * length / n,
                                       rng.uniform(-0.12, 0.12) * sc.lane_width / 0.6,
                                       rng.uniform(-8, 8))
                key = f"{seed}/{style}/{i}"
                labels.append({"file": key, **sc.labels(x, y, yaw)})
                dets[key] = det.detect(sc.render(x, y, yaw, frame_seed=i)).to_json()
    r = evaluate(labels, dets)
    print(r.table())
    # margins: twice the standard error of the pooled figure over the seeds (F1 0.031,
    # precision 0.016 from the per-seed spread 0.035), MAPD per seed 0.31-0.64 px
    assert r.images.f1 >= 0.876 - 2 * 0.031
    assert r.images.precision >= 0.982 - 2 * 0.016
    assert r.mapd_mean() <= 0.8

"""Guards on the real labelled images and the real RC-car drive (../shared/data). The asserted
figures are what the detector reaches now, with a small margin."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import ego_segments_from_instances, evaluate, load_labels
from tests.conftest import dataset


def _run(labels_path, preset):
    det = LaneDetector(load_config(preset))
    entries, base = load_labels(labels_path)
    dets = {e["file"]: det.detect(cv2.imread(str(base / e["file"]))).to_json() for e in entries}
    return evaluate(entries, dets, threshold=5.0)


def test_udacity_road_with_tum_negatives():
    r = _run(dataset("lanes_udacity_p1") / "labels.json", "road")
    c = r.images
    print(r.table())
    assert c.tp + c.fn == 6 and c.tn + c.fp == 10
    assert (c.tp, c.fp, c.fn, c.tn) == (6, 0, 0, 10)   # measured: F1 1.0
    assert r.mapd_mean() <= 0.35                         # measured: 0.25 px


def test_donkeycar_tape_labels():
    r = _run(dataset("donkeycar_tub_outdoor_sigsfig") / "lane_labels.json", "tape")
    print(r.table())
    assert r.images.f1 >= 0.90                           # measured: 0.947 (18 TP, 2 FN)
    assert r.mapd_mean() <= 0.60                         # measured: 0.50 px


@pytest.fixture(scope="module")
def donkey_drive():
    from lanefollow.cli import steer_series

    tub = dataset("donkeycar_tub_outdoor_sigsfig")
    return steer_series(tub, load_config("tape"), sides=False)


def test_donkeycar_sign_convention_is_inverted_for_this_car(donkey_drive):
    """PROVENANCE: -1 = full left under the donkeycar convention, not checked for this car.
    Checked here: the heading to the lanes' vanishing point (positive = lane runs off to the
    right) is strongly ANTI-correlated with the logged user/angle, so this car logs positive =
    LEFT. (An independent check, the horizontal image motion of the far scene 4 frames later,
    gives the same: the camera turns right after user/angle = -1.)"""
    raw = donkey_drive["manual"]
    assert np.corrcoef(np.nan_to_num(donkey_drive["derived"]), raw)[0, 1] < -0.4


def test_donkeycar_derived_steer_agrees_with_the_human(donkey_drive):
    from lanefollow.cli import agreement

    human = -donkey_drive["manual"]  # to our convention (positive = right), see above
    agree, corr = agreement(donkey_drive["derived"], human, clear=0.3)
    assert agree >= 0.95   # measured 0.987 on 606 frames with |steer| >= 0.3
    assert corr >= 0.55    # measured 0.63


def test_udacity_with_the_default():
    """The adaptive default (no preset named) on the Udacity P1 highway frames and the TUM
    negatives: it picks the dash-cam settings by confidence (adaptive.AdaptiveDetector) and keeps
    that choice for the differently sized negatives of the same run."""
    r = _run(dataset("lanes_udacity_p1") / "labels.json", "auto")
    c = r.images
    assert (c.tp, c.fp, c.fn, c.tn) == (6, 0, 0, 10)   # measured: F1 1.0
    assert r.mapd_mean() <= 0.35                         # measured: 0.25 px


@pytest.mark.slow
def test_donkeycar_sigsfig_drive_with_the_default():
    """The adaptive default on the SigsFig tub (orange tape on a white tarp, the car body in
    view, no car-specific exclusion): here the Hough search on the channel it picks (yellow;
    scores 2023 vs 153 for white) is more confident than traced bands for most of the drive.
    Measured: sign agreement 0.980 on 596 frames with |steer| >= 0.3 (the tape preset: 0.987),
    correlation 0.63; deterministic. Caveat: adaptive.HOUGH_PREF, which decides between the two
    methods, was set after measuring this drive and the granite tubs, so 0.980 is not a
    held-out figure."""
    from lanefollow.cli import agreement, steer_series

    s = steer_series(dataset("donkeycar_tub_outdoor_sigsfig"), load_config("auto"), sides=False)
    agree, corr = agreement(s["derived"], -s["manual"], clear=0.3)
    assert agree >= 0.975 and corr >= 0.6


def test_tusimple_ego_labels_from_instance_masks():
    """evaluate.ego_segments_from_instances on the TuSimple LaneNet frames: the ego lane's two
    markings (the lanes reaching the bottom either side of the centre: grey levels 70 and 120 in
    all six masks), each a straight segment lying on its mask within 1.5 px along its length (the
    end rows of a rasterised line are partial and not checked; LABELS.md: at most about 1.5 px
    anywhere along a segment)."""
    root = dataset("lanes_tusimple_lanenet")
    for i in range(6):
        mask = cv2.imread(str(root / "gt_instance_image" / f"{i:04d}.png"), cv2.IMREAD_UNCHANGED)
        labs = ego_segments_from_instances(mask)
        for side, level in (("left", 70), ("right", 120)):
            seg = labs[side]
            assert seg is not None and seg[1] > seg[3] and seg[1] >= 690
            ys, xs = np.nonzero(mask == level)
            for t in np.linspace(0.05, 0.95, 10):
                y = seg[1] + t * (seg[3] - seg[1])
                x = seg[0] + t * (seg[2] - seg[0])
                row = xs[ys == int(round(y))]
                assert row.size >= 3 and abs(row.mean() - x) <= 1.5, (i, side, t)
        lx, rx = labs["left"][0], labs["right"][0]
        assert lx < 639.5 < rx


@pytest.mark.slow
def test_granite_tub_drive_with_the_default():
    """Sign agreement of the derived steer with the logged one on a held-out granite tub
    (smanhuang 34: white tape on glossy granite, ceiling-light reflections), default settings,
    frames with |steer| >= 0.5 from the drive start (the operator's first steer command,
    evaluate.drive_start; the frames before show the operator at the laptop), a frame without a
    steer counting as a miss. The tub logs + = right: steer -1 runs are left bends (checked on
    frames 172-200 of tub 10). Measured: 0.751 on 555 frames (tub 10, used while developing:
    0.798; tub 35: 0.747). The issue's target 0.85 is NOT met."""
    from lanefollow.cli import steer_series
    from lanefollow.evaluate import drive_start, sign_agreement

    tub = dataset("donkeycar_tub_indoor_granite") / "smanhuang_tub_34_24-04-23"
    s = steer_series(tub, load_config("auto"), sides=False)
    start = drive_start(s["manual"])
    assert start == 63
    agree, n = sign_agreement(s["derived"], s["manual"], s["source"] != 4, 0.5, start)
    print(f"sign agreement {agree:.3f} on {n} frames")
    assert n == 555 and agree >= 0.72

"""Guards on the real labelled images and the real RC-car drive (../shared/data). The asserted
figures are what the detector reaches now, with a small margin."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import evaluate, load_labels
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

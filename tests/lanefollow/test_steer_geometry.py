"""The seed study's finding with exact pinhole geometry (camera 19 cm, lane 120 cm): offset from
the lane centre and heading straight, the vanishing-point steer stays at zero while the
intercept-angle steer turns back to the centre; plus the missing-boundary rules."""

from __future__ import annotations

import pytest

from lanefollow.boundaries import LaneBoundaries, LaneDetector
from lanefollow.config import load_config
from lanefollow.geometry import clip_to_image, lane_lines, render_lane_image
from lanefollow.steer import (
    SteerEstimator,
    geometric_angle_sum,
    intercept_angle_steer,
    intercept_angles,
    vanishing_point_steer,
)

CFG = load_config("kart")
W, H = CFG.width, CFG.height


def _b(offset_cm: float, yaw: float = 0.0) -> LaneBoundaries:
    left, right = lane_lines(CFG, offset_cm, yaw)
    return LaneBoundaries(left, right)


@pytest.mark.parametrize("offset", [10.0, 20.0, 35.0])
def test_offset_heading_straight_vp_zero_intercept_corrects(offset):
    for sign in (1.0, -1.0):
        b = _b(sign * offset)
        vp, _ = vanishing_point_steer(b, W, H, CFG.s_max_deg)
        ia, _ = intercept_angle_steer(b, W, H, CFG.s_max_deg)
        assert abs(vp) < 1e-9                      # heading-only: sees nothing wrong
        assert ia * sign < -0.1                    # right of centre -> steer left, and back
    # monotone in the offset
    s = [intercept_angle_steer(_b(o), W, H, 90.0)[0] for o in (0, 10, 20, 30)]
    assert s[0] == pytest.approx(0.0, abs=1e-9) and s[0] > s[1] > s[2] > s[3]


def test_heading_error_both_methods_steer_back():
    b = _b(0.0, yaw=5.0)  # kart points right of the lane
    assert vanishing_point_steer(b, W, H, CFG.s_max_deg)[0] < -0.05
    assert intercept_angle_steer(b, W, H, CFG.s_max_deg)[0] < -0.05


def test_missing_boundary_rules():
    for offset in (-25.0, -10.0, 0.0, 10.0, 25.0):
        both = intercept_angle_steer(_b(offset), W, H, 30.0)[0]
        left_only = LaneBoundaries(_b(offset).left, None)
        right_only = LaneBoundaries(None, _b(offset).right)
        for one in (left_only, right_only):
            w, _ = intercept_angle_steer(one, W, H, 30.0, "width", None, (CFG, None))
            assert w == pytest.approx(both, abs=1e-6)  # exact with no heading error
            s, _ = intercept_angle_steer(one, W, H, 30.0, "sum", geometric_angle_sum(CFG))
            assert s * both >= 0 or abs(both) < 1e-9  # same direction, only approximate
    # the seed's handling (missing angle 0) steers the wrong way here: kart 20 cm right of the
    # centre, only the left boundary seen -> it steers right, further off
    ext, _ = intercept_angle_steer(LaneBoundaries(_b(20.0).left, None), W, H, 30.0, "extreme")
    assert ext > 0 > intercept_angle_steer(_b(20.0), W, H, 30.0)[0]


def test_angle_sum_only_nearly_constant():
    s0 = sum(intercept_angles(_b(0.0), W, H))
    s20 = sum(intercept_angles(_b(20.0), W, H))
    assert s0 == pytest.approx(geometric_angle_sum(CFG))
    assert 0.8 * s0 < s20 < s0  # drops with the offset (second order), hence the "width" rule


def test_estimator_learns_sum_and_detector_on_exact_geometry():
    est = SteerEstimator(CFG)
    for offset in (-20.0, -5.0, 0.0, 12.0, 30.0):
        img = render_lane_image(CFG, offset, noise=2.0, seed=int(offset) + 50)
        det = LaneDetector(CFG).detect(img)
        assert det.count == 2, det.reason
        truth = [clip_to_image(s, W, H) for s in lane_lines(CFG, offset)]
        for got, want in zip((det.left, det.right), truth, strict=True):
            assert got is not None and want is not None
            from lanefollow.evaluate import mapd

            assert mapd(want, got) < 1.0
        v, _ = est(det, W, H)
        exact = intercept_angle_steer(_b(offset), W, H, CFG.s_max_deg)[0]
        assert v == pytest.approx(exact, abs=0.05)
    assert est.angle_sum == pytest.approx(geometric_angle_sum(CFG), rel=0.1)


def test_vanishing_steer_with_one_boundary_to_the_runs_horizon():
    """``vanishing_one_boundary = "horizon"``: after VP_MIN frames with both boundaries, a frame
    with one is steered towards where it meets their vanishing row, which on exact geometry is
    the two-boundary heading (the seed's extreme-column rule steers off to the other side)."""
    from dataclasses import replace

    from lanefollow.steer import VP_MIN

    cfg = replace(CFG, steer_method="vanishing", vanishing_one_boundary="horizon")
    est = SteerEstimator(cfg)
    seed_rule = SteerEstimator(replace(cfg, vanishing_one_boundary="extreme"))
    for _ in range(VP_MIN):
        est(_b(0.0, yaw=4.0), W, H)
    both, _ = est(_b(0.0, yaw=4.0), W, H)
    assert both < -0.05
    for one in (LaneBoundaries(_b(0.0, yaw=4.0).left, None),
                LaneBoundaries(None, _b(0.0, yaw=4.0).right)):
        got, why = est(one, W, H)
        assert got == pytest.approx(both, abs=0.02) and "horizon" in why
        ext, _ = seed_rule(one, W, H)
        assert abs(ext - both) > 0.1

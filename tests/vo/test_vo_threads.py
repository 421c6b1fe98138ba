"""The VO's speed paths must not change results: the read-ahead thread, the bundle adjustment
solved beside the next frame's correspondences, the vectorised BA Jacobians, the epipolar gate."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import dataset
from vo.ba import BAProblem, _jacobians, _residuals
from vo.config import VOConfig
from vo.odometry import run_vo
from vo.pose import epipolar_errors_px, inv_T, make_T
from vo.sources import open_source
from vo.threads import prefetch

K = np.array([[700.0, 0, 420], [0, 690.0, 240], [0, 0, 1]])


def _rot(w: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3, 1))[0]


# ---- prefetch -------------------------------------------------------------------------------
def test_prefetch_keeps_order_and_runs_in_another_thread():
    main = threading.get_ident()
    out = list(prefetch(range(20), lambda x: (x * x, threading.get_ident())))
    assert [x for x, _ in out] == list(range(20))
    assert [r[0] for _, r in out] == [x * x for x in range(20)]
    assert all(r[1] != main for _, r in out)


def test_prefetch_raises_at_the_failing_item():
    def work(x):
        if x == 3:
            raise ValueError("bad frame 3")
        return x

    got = []
    with pytest.raises(ValueError, match="bad frame 3"):
        for x, _ in prefetch(range(10), work):
            got.append(x)
    assert got == [0, 1, 2]


def test_prefetch_stops_reading_when_closed_early():
    read = []

    def items():
        for i in range(1000):
            read.append(i)
            yield i

    for x, _ in prefetch(items(), lambda x: x, depth=2):
        if x == 4:
            break
    assert len(read) <= 4 + 1 + 2    # what was used, plus at most the read-ahead


# ---- identical results -------------------------------------------------------------------
@pytest.fixture(scope="module")
def kitti20():
    src = open_source(dataset("kitti06_vo"), max_frames=20)
    return src, list(src)


@pytest.mark.parametrize("features,matcher", [("sift", "bf"), ("orb", "klt"), ("orb", "flann")])
def test_threads_do_not_change_the_trajectory(kitti20, features, matcher):
    src, frames = kitti20
    cfg = VOConfig(features=features, matcher=matcher)
    fast = run_vo(frames, src.camera, cfg)
    plain = run_vo(frames, src.camera, cfg.replace(ba_async=False), read_ahead=False)
    assert fast.stats.keyframes == plain.stats.keyframes >= 3
    np.testing.assert_array_equal(fast.trajectory.poses, plain.trajectory.poses)
    assert fast.stats.status == plain.stats.status


# ---- BA Jacobians against finite differences ----------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_ba_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    T = make_T(_rot(rng.normal(0, 0.3, 3)), rng.normal(0, 0.5, 3))
    Xc = np.column_stack((rng.uniform(-3, 3, 6), rng.uniform(-2, 2, 6), rng.uniform(2, 30, 6)))
    Tinv = inv_T(T)
    X = Xc @ Tinv[:3, :3].T + Tinv[:3, 3]
    prob = BAProblem(T[None], np.zeros(1, bool), X, np.zeros(6, int), np.arange(6),
                     np.zeros((6, 2)))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    r0, Xc0, z0, R0 = _residuals(prob.poses, prob.points, prob, fx, fy, cx, cy)
    J = _jacobians(Xc0, z0, R0, fx, fy)
    h = 1e-6
    num = np.zeros_like(J)
    for k in range(6):                       # left perturbation T <- exp(d) T, d = (w, v)
        d = np.zeros(6)
        d[k] = h
        Td = make_T(_rot(d[:3]), d[3:]) @ T
        r1 = _residuals(Td[None], X, prob, fx, fy, cx, cy)[0]
        num[:, :, k] = (r1 - r0) / h
    for k in range(3):
        Xd = X.copy()
        Xd[:, k] += h
        r1 = _residuals(prob.poses, Xd, prob, fx, fy, cx, cy)[0]
        num[:, :, 6 + k] = (r1 - r0) / h
    np.testing.assert_allclose(J, num, rtol=1e-4, atol=1e-3)


# ---- epipolar gate --------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.5, 20.0))
def test_epipolar_error_is_zero_for_true_pairs_and_grows_with_displacement(seed, shift):
    rng = np.random.default_rng(seed)
    T21 = make_T(_rot(rng.normal(0, 0.05, 3)), rng.normal(0, 1.0, 3) + [0, 0, 0.5])
    X = np.column_stack((rng.uniform(-4, 4, 50), rng.uniform(-2, 2, 50), rng.uniform(5, 40, 50)))
    X2 = X @ T21[:3, :3].T + T21[:3, 3]
    keep = X2[:, 2] > 1
    X, X2 = X[keep], X2[keep]
    p1 = (X[:, :2] / X[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    p2 = (X2[:, :2] / X2[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    assert np.all(epipolar_errors_px(T21, p1, p2, K) < 1e-6)
    # move each point in image 2 perpendicular to its epipolar line by `shift` pixels
    t = T21[:3, 3]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ T21[:3, :3]
    x1 = np.column_stack(((p1 - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(p1))))
    line = x1 @ E.T
    n = line[:, :2] / np.linalg.norm(line[:, :2], axis=1, keepdims=True)
    f = 0.5 * (K[0, 0] + K[1, 1])
    p2s = p2 + shift * n * [K[0, 0] / f, K[1, 1] / f]
    err = epipolar_errors_px(T21, p1, p2s, K)
    # the Sampson distance shares the displacement between both images: about shift/2 .. shift
    assert np.all(err > 0.3 * shift) and np.all(err < 1.2 * shift)


def test_prediction_follows_the_timestamps():
    """A dropped frame shows as a longer time step: the constant-velocity prediction moves
    three steps when three frame intervals passed; without usable timestamps, one per frame."""
    from vo.motion import MotionModel

    m = MotionModel()
    T0, T1 = np.eye(4), np.eye(4)
    T1[2, 3] = -1.0                                   # world->camera: 1 m forward
    m.remember(0, 0.0, T0)
    m.remember(1, 0.1, T1)
    # frames at 0.2 and 0.3 s were dropped
    np.testing.assert_allclose(m.predict(2, 0.4, True, None)[2, 3], -4.0)
    np.testing.assert_allclose(m.predict(2, float("nan"), True, None)[2, 3], -2.0)
    # before the map exists: the last tracked pose; with none tracked yet, the fallback
    np.testing.assert_allclose(m.predict(2, 0.4, False, None), T1)
    np.testing.assert_allclose(MotionModel().predict(0, 0.0, True, T0 + 1), T0 + 1)
    assert m.speed() == (10.0, True)                  # 1 map unit in 0.1 s


def test_vo_predicts_with_the_frame_timestamps():
    """The VO gives the motion model the timestamps of its frames and of the one in work."""
    from vo.camera import PinholeCamera
    from vo.odometry import MonocularVO
    from vo.vomap import FrameRecord

    vo = MonocularVO(PinholeCamera(700, 700, 600, 180, 1226, 370))
    T1 = np.eye(4)
    T1[2, 3] = -1.0
    vo.initialised = True
    for ts in (0.0, 0.1):
        vo.records.append(FrameRecord(0, np.eye(4), ts, "tracked"))
    vo._remember(0, np.eye(4))
    vo._remember(1, T1)
    vo._ts = 0.4                                      # frames at 0.2 and 0.3 s were dropped
    np.testing.assert_allclose(vo._predict(2)[2, 3], -4.0)
    vo._ts = float("nan")
    np.testing.assert_allclose(vo._predict(2)[2, 3], -2.0)

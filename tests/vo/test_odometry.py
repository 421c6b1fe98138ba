"""Monocular VO on real sequences (../shared/data): accuracy, scale consistency under irregular
frame rates, metric scale from the camera height, rotation-only motion, and frames without
features. Figures measured on this machine are in the comments; thresholds are the targets."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import dataset
from vo.config import VOConfig
from vo.evaluate import ate, rpe
from vo.odometry import run_vo
from vo.sources import open_source

pytestmark = pytest.mark.slow

DROP_PATTERN = (1, 1, 3, 1, 3)   # kept frames 0,1,2,5,6,9,10,11,14,...: steps vary 3x


def _kitti(**kw):
    return open_source(dataset("kitti06_vo"), **kw)


@pytest.fixture(scope="module")
def kitti_frames():
    src = _kitti()
    return src, list(src)


@pytest.fixture(scope="module")
def sift_bf(kitti_frames):
    src, frames = kitti_frames
    return run_vo(frames, src.camera, VOConfig(features="sift", matcher="bf"))


def test_kitti_sift_bf_accuracy(kitti_frames, sift_bf):
    src, frames = kitti_frames
    tr, st = sift_bf.trajectory, sift_bf.stats
    assert len(tr) == len(frames) == 51
    np.testing.assert_allclose(tr.timestamps, src.groundtruth.timestamps)
    e = ate(src.groundtruth, tr, "sim3").rmse
    assert e <= 0.08                        # measured 0.025 m over 59.9 m
    assert len(st.failed) == 0
    assert st.keyframes >= 10 and np.median(st.inliers) >= 60
    assert np.mean(st.matches_after) < np.mean(st.matches_before)


def test_kitti_orb_bf_accuracy(kitti_frames):
    src, frames = kitti_frames
    res = run_vo(frames, src.camera, VOConfig(features="orb", matcher="bf"))
    # measured 0.094 m (ORB is chaotic here: 0.05-0.26 m over start offsets 0-4)
    assert ate(src.groundtruth, res.trajectory, "sim3").rmse <= 0.15


def test_kitti_orb_klt_accuracy(kitti_frames):
    src, frames = kitti_frames
    res = run_vo(frames, src.camera, VOConfig(features="orb", matcher="klt"))
    assert ate(src.groundtruth, res.trajectory, "sim3").rmse <= 0.08   # measured 0.028 m
    assert res.stats.keyframes < len(frames) // 2                       # KLT: sparse keyframes


def _drop_ids(phase: int, n: int = 51) -> list[int]:
    ids, i, k = [], 0, phase
    while i < n:
        ids.append(i)
        i += DROP_PATTERN[k % len(DROP_PATTERN)]
        k += 1
    return ids


def test_irregular_frame_steps_keep_one_scale(kitti_frames, sift_bf):
    """Frames dropped so that the step between used frames varies 3x, at the pattern's five
    phases (one run is a lottery: single runs scatter 0.02-0.04 m, at the few-cm accuracy of
    KITTI's GPS/INS ground truth)."""
    src_all, _ = kitti_frames
    assert _drop_ids(0)[:9] == [0, 1, 2, 5, 6, 9, 10, 11, 14]
    e_drop = []
    for phase in range(len(DROP_PATTERN)):
        src = _kitti(indices=_drop_ids(phase))
        gt = src.groundtruth
        steps = np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)
        assert steps.max() / steps.min() > 2.8
        res = run_vo(list(src), src.camera, VOConfig())
        e_drop.append(ate(gt, res.trajectory, "sim3").rmse)
        # the estimated step lengths follow the true 3x changes (unit steps would not)
        est = np.linalg.norm(np.diff(res.trajectory.positions, axis=0), axis=1)
        ratio = est / steps
        assert np.std(ratio / np.median(ratio)) < 0.05
    e_all = ate(src_all.groundtruth, sift_bf.trajectory, "sim3").rmse
    # measured: phases 0.037 0.024 0.018 0.027 0.038 m (median 0.027) vs all frames 0.025 m:
    # 1.07x (before the track fusion, fuse_points: median 0.038 vs 0.028, 1.36x). The
    # all-frames figure itself is a lottery too: over start offsets 0-9 it is 0.013-0.025 m
    # (median 0.020). Over five phases x starts 0-3 (20 runs) the drop median is 0.027 m
    # against 0.022 m for all frames from the same starts: 1.19x (notes/STATUS.md).
    assert max(e_drop) <= 0.08
    assert np.median(e_drop) <= 1.25 * e_all


def test_start_with_little_parallax_keeps_the_first_frames():
    """From frame 3 with frames dropped (3, 6, 7, 10, ...) the first keyframe leaves the view
    before its median parallax reaches the 1 deg needed to start the map (11.8 and 12.3 px of
    12.3). The map used to restart from frame 7 with frames 3-7 left at one position (ATE
    0.87 m); now it starts with the parallax there is (init_parallax_fading_deg)."""
    ids = [i + 3 for i in _drop_ids(2, 48)]
    assert ids[:4] == [3, 6, 7, 10]
    src = _kitti(indices=ids)
    res = run_vo(list(src), src.camera, VOConfig())
    gt = src.groundtruth
    est = np.linalg.norm(np.diff(res.trajectory.positions, axis=0), axis=1)
    steps = np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)
    ratio = est / steps
    assert ratio[:3].min() > 0.5 * np.median(ratio)     # no frozen start
    assert ate(gt, res.trajectory, "sim3").rmse <= 0.08  # measured 0.020 m


def test_broken_tracks_are_linked_to_their_old_points(kitti_frames, sift_bf):
    src, frames = kitti_frames
    assert VOConfig().fuse and not VOConfig(camera_height=1.65).fuse
    assert VOConfig(camera_height=1.65, fuse_points=True).fuse
    assert sift_bf.stats.fused_points > 0                          # measured 14
    off = run_vo(frames, src.camera, VOConfig(fuse_points=False))
    assert off.stats.fused_points == 0
    # measured 0.028 m without (0.025 with); both within the target
    assert ate(src.groundtruth, off.trajectory, "sim3").rmse <= 0.08


def test_kitti_camera_height_gives_metric_scale(kitti_frames):
    src, frames = kitti_frames
    res = run_vo(frames, src.camera, VOConfig(camera_height=1.65))
    gt = src.groundtruth
    assert ate(gt, res.trajectory, "sim3").rmse <= 0.05          # measured 0.035 m
    e_se3 = ate(gt, res.trajectory, "se3").rmse
    # measured 0.041 m (0.07 %) with the frame-to-frame road tracks (keyframe map points alone:
    # 0.45 m, 0.75 %)
    assert e_se3 <= 0.02 * gt.path_length()
    assert res.stats.ground_keyframes >= 20                      # measured 93 planes


def test_tum_rotation_dominant_distorted():
    src = open_source(dataset("tum_fr1_rpy_vo"))
    assert src.camera.is_distorted
    frames = list(src)
    gt = src.groundtruth
    for cfg, rmse_max, rpe10_max in ((VOConfig(), 2.0, 12.0),
                                     (VOConfig(features="orb", matcher="klt"), 0.8, 2.0)):
        res = run_vo(frames, src.camera, cfg)
        tr = res.trajectory
        assert len(tr) == 150
        assert np.all(np.isfinite(tr.poses))
        r1 = rpe(gt, tr)
        # GT turns 2.0 deg per frame (19.6 deg per 10 frames); measured SIFT+BF median 0.34,
        # RMSE 1.29 (14 blurred frames filled by prediction); ORB+KLT median 0.34, RMSE 0.57
        assert np.median(r1.rot_errors_deg) < 0.5
        assert r1.rot_deg.rmse < rmse_max
        assert rpe(gt, tr, delta=10).rot_deg.rmse < rpe10_max   # measured 8.4 / 1.85
        a = ate(gt, tr, "sim3")
        assert a.rmse < 0.06                                     # measured 0.035 / 0.034 m
        # no invented translation: the aligned path is not longer than 1.5x the true 0.39 m
        assert a.alignment.scale * tr.path_length() < 1.5 * gt.path_length()
        assert len(res.stats.failed) <= 25


def test_black_frame_is_filled_and_reported(kitti_frames):
    src, frames = kitti_frames
    frames = list(frames[:30])
    black = frames[15]
    frames[15] = type(black)(black.index, black.timestamp, np.zeros_like(black.image),
                             black.camera, black.gt_pose)
    for cfg in (VOConfig(), VOConfig(features="orb", matcher="klt")):
        res = run_vo(frames, src.camera, cfg)
        assert len(res.trajectory) == 30
        assert res.stats.failed == [15]
        assert res.stats.status[15] == "filled"
        gt = src.groundtruth.subset(np.arange(30))
        assert ate(gt, res.trajectory, "sim3").rmse < 0.1


# ---- kart at the renderer's default 30 frames/s (6.7 cm between frames) -------------------
KART30 = dict(track="utrack", laps=0.5, seed=2, cameras=("centre",), fps=30, speed=2.0,
              max_frames=150)


@pytest.fixture(scope="module")
def kart30():
    try:
        from vo.sim.record import render_recording
    except ImportError as e:  # pragma: no cover - the renderer is part of the repo
        pytest.skip(f"the kart renderer is not available: {e}")
    from vo.demo import cache_dir

    out = cache_dir() / "vo-kart30-utrack-s2-150"
    if not (out / "COMPLETE").exists():
        render_recording(out=out, progress=False, **KART30)
    src = open_source(out, cam="centre")
    return src, list(src)


@pytest.mark.parametrize("features,matcher,max_kf", [("sift", "bf", 0.25),
                                                     ("orb", "klt", 0.25)])
def test_kart_30fps_sparse_keyframes(kart30, features, matcher, max_kf):
    # before the parallax gate: a keyframe on almost every frame, the map starved on tiny
    # baselines (1510 keyframes of 1524 frames, ATE 12-15 % of the path; 147 of these 150)
    src, frames = kart30
    res = run_vo(frames, src.camera, VOConfig(features=features, matcher=matcher))
    gt = src.groundtruth
    assert len(res.trajectory) == len(gt) == 150
    e = ate(gt, res.trajectory, "sim3").rmse
    assert 100 * e / gt.path_length() <= 0.5       # measured 0.094 % (sift), 0.10 % (klt)
    assert res.stats.keyframes <= max_kf * len(frames)   # measured 18 / 150, 16 / 150
    assert len(res.stats.failed) == 0
    assert res.stats.status.count("tracked") >= len(frames) // 2


@pytest.mark.parametrize("features,matcher", [("sift", "bf"), ("orb", "klt")])
def test_kart_camera_height_gives_metric_scale(kart30, features, matcher):
    # the kart camera is 19 cm above the road; SIFT keyframes see almost no mapped road points
    # (before the road tracks: no plane at all, SE(3) ATE 4.5 % of the path)
    src, frames = kart30
    res = run_vo(frames, src.camera, VOConfig(features=features, matcher=matcher,
                                              camera_height=0.19))
    gt = src.groundtruth
    e_se3 = ate(gt, res.trajectory, "se3").rmse
    assert e_se3 <= 0.01 * gt.path_length()     # measured 0.19 % (sift), 0.14 % (klt)
    assert res.stats.ground_keyframes >= 50      # measured 123 / 141 of 150 frames

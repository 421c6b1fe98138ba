"""The VO's keyframes as data (vo.vomap.MapSnapshot): they reproduce the trajectory and carry
what loop closure and offline bundle adjustment need."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.conftest import dataset
from vo.config import VOConfig
from vo.odometry import run_vo
from vo.sources import open_source
from vo.vomap import MapPoints, covisibility


@pytest.fixture(scope="module")
def kitti_run():
    src = open_source(dataset("kitti06_vo"), max_frames=20)
    return run_vo(list(src), src.camera, VOConfig())


def test_snapshot_reproduces_the_trajectory(kitti_run):
    snap, tr = kitti_run.map, kitti_run.trajectory
    assert snap is not None and snap.scale == 1.0
    assert len(snap.frame_kf) == len(tr) == 20
    kf_pose = {kf.id: kf.T_wc for kf in snap.keyframes}
    for row in range(len(tr)):
        T_cw = snap.frame_T_rel[row] @ np.linalg.inv(kf_pose[int(snap.frame_kf[row])])
        np.testing.assert_allclose(np.linalg.inv(T_cw), tr.poses[row], atol=1e-9)
    for kf in snap.keyframes:
        np.testing.assert_allclose(kf.T_wc, tr.poses[kf.frame], atol=1e-9)
        assert kf.timestamp == tr.timestamps[kf.frame]
        assert len(kf.xy) == len(kf.pids) == len(kf.desc)
        assert kf.pids.max() < len(snap.points)
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.keyframes[0].id = 5                      # frozen: consumers cannot change the VO


def test_keyframes_see_each_other_and_their_points(kitti_run):
    snap = kitti_run.map
    assert len(snap.keyframes) >= 3
    ids = {kf.id for kf in snap.keyframes}
    for kf in snap.keyframes:
        assert set(kf.covisible) <= ids - {kf.id}
        for other in kf.covisible:                    # symmetric
            assert kf.id in snap.keyframe(other).covisible
    # consecutive keyframes of a forward drive share many points
    assert any(len(kf.covisible) for kf in snap.keyframes)
    # a keyframe's live points project near its features (residuals of the final BA)
    kf = snap.keyframes[len(snap.keyframes) // 2]
    ok = (kf.pids >= 0)
    ok[ok] = snap.point_alive[kf.pids[ok]]
    X = snap.points[kf.pids[ok]]
    T_cw = np.linalg.inv(kf.T_wc)
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = np.column_stack((snap.camera.fx * Xc[:, 0] / Xc[:, 2] + snap.camera.cx,
                          snap.camera.fy * Xc[:, 1] / Xc[:, 2] + snap.camera.cy))
    assert np.median(np.linalg.norm(uv - kf.xy[ok], axis=1)) < 2.0


def test_covisibility_counts_shared_live_points():
    pts = MapPoints()
    pts.add(np.zeros((30, 3)))
    pts.alive[25:] = False
    a, b, c = np.arange(0, 20), np.arange(5, 30), np.array([-1, 0, 1, 2])
    cov = covisibility({0: a, 1: b, 2: c}, pts, min_shared=3)
    assert cov[0] == (1, 2)          # 15 shared with 1, 3 with 2
    assert cov[1] == (0,)            # 20..24 alive only: 15 shared with 0; none with 2
    assert cov[2] == (0,)

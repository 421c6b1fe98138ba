"""Trajectory files, association and interpolation (vo.trajectory)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dataset
from vo.errors import VOError
from vo.trajectory import Trajectory, associate, quat_to_rot, rot_to_quat


def _random_traj(n: int, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = quat_to_rot(q)
    P[:, :3, 3] = rng.normal(scale=10, size=(n, 3))
    return Trajectory(np.sort(rng.uniform(0, 100, n)), P)


def test_tum_and_kitti_round_trip(tmp_path: Path):
    t = _random_traj(50)
    t.to_tum(tmp_path / "a.txt")
    back = Trajectory.load(tmp_path / "a.txt")
    assert np.allclose(back.poses, t.poses, atol=1e-8)
    assert np.allclose(back.timestamps, t.timestamps, atol=1e-6)
    t.to_kitti(tmp_path / "b.txt")
    kb = Trajectory.load(tmp_path / "b.txt")
    assert np.allclose(kb.poses, t.poses, atol=1e-8)
    assert np.array_equal(kb.timestamps, np.arange(50))
    # writing what was read gives the same text (stable at printing precision)
    kb.to_kitti(tmp_path / "c.txt")
    assert (tmp_path / "c.txt").read_text() == (tmp_path / "b.txt").read_text()


def test_real_files_load():
    k = Trajectory.load(dataset("gt_trajectories_only") / "kitti_00_poses.txt")
    assert len(k) == 4541 and k.path_length() == pytest.approx(3724.2, abs=0.5)
    t = Trajectory.load(dataset("tum_fr1_rpy_vo") / "groundtruth.txt")
    assert len(t) == 507


def test_quaternion_conventions():
    q = np.array([[0.0, 0.0, np.sin(0.25), np.cos(0.25)]])  # 0.5 rad about z
    R = quat_to_rot(q)[0]
    assert np.allclose(R[:2, :2], [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    assert np.allclose(quat_to_rot(-q), R)
    assert np.allclose(rot_to_quat(R[None]), q)
    with pytest.raises(VOError):
        quat_to_rot(np.zeros((1, 4)))


def test_kitti_rejects_non_rotation(tmp_path: Path, caplog):
    f = tmp_path / "p.txt"
    f.write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(VOError, match="not a rotation") as e:
        Trajectory.load(f)
    assert e.value.path == f
    f.write_text("-1 0 0 0 0 1 0 0 0 0 1 0\n")  # a reflection
    with pytest.raises(VOError, match="not a rotation"):
        Trajectory.load(f)
    f.write_text("0 -2 0 5 2 0 0 6 0 0 2 7\n")  # 2 x a rotation: Sim(3)-multiplied pose
    t = Trajectory.load(f)
    assert "scaled rotation" in caplog.text
    assert np.allclose(t.rotations[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.allclose(t.positions[0], [5, 6, 7])


def test_associate_one_to_one():
    a = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    b = np.array([0.001, 0.099, 0.105, 0.31, 1.0])
    ia, ib = associate(a, b, max_dt=0.02)
    assert list(ia) == [0, 1, 3] and list(ib) == [0, 1, 3]
    ia, ib = associate(a, b + 0.5, max_dt=0.02, offset=-0.5)
    assert list(ia) == [0, 1, 3]
    assert associate(a, np.zeros(0))[0].size == 0


def test_interpolate_slerp_and_sign_flips():
    from vo.evaluate import rotation_angle

    P = np.tile(np.eye(4), (3, 1, 1))
    q = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.5), np.cos(0.5)], [0, 0, np.sin(1), np.cos(1)]])
    q[1] *= -1  # same rotation, opposite sign: must not take the long way round
    P[:, :3, :3] = quat_to_rot(q)
    P[:, :3, 3] = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    traj = Trajectory([0.0, 1.0, 2.0], P)
    out, mask = traj.interpolate([0.5, 1.0, 1.75, 2.5, 5.0], max_gap=1.5, max_dt=0.6)
    assert list(mask) == [True, True, True, True, False]
    assert np.allclose(out.positions[:, 0], [0.5, 1.0, 1.75, 2.0])
    assert rotation_angle(out.rotations[0])[0] == pytest.approx(0.5)  # half of 1 rad
    assert rotation_angle(out.rotations[2])[0] == pytest.approx(1.75)
    out2, mask2 = traj.interpolate([0.5], max_gap=0.5, max_dt=0.01)
    assert not mask2.any() and len(out2) == 0

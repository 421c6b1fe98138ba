"""Trajectory metrics (vo.evaluate) against evo on real ground truth."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dataset
from vo.errors import VOError
from vo.evaluate import (
    align,
    apply_similarity,
    associate_trajectories,
    ate,
    evaluate,
    kitti_errors,
    rotation_angle,
    rpe,
    umeyama,
)
from vo.trajectory import Trajectory

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core import sync  # noqa: E402
from evo.tools import file_interface  # noqa: E402


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle)[0]


def perturb(gt: Trajectory, seed: int = 0, scale: float = 1.0, drift: float = 0.002,
            rot_noise_deg: float = 0.3) -> Trajectory:
    """A plausible VO estimate: random-walk position drift, rotation noise, a rigid/similarity
    transform of the whole thing (what alignment has to undo)."""
    rng = np.random.default_rng(seed)
    P = gt.poses.copy()
    P[:, :3, 3] += np.cumsum(rng.normal(0, drift, (len(P), 3)), axis=0)
    for i in range(len(P)):
        P[i, :3, :3] = P[i, :3, :3] @ _rot(rng.normal(size=3), np.radians(rng.normal(0,
                                                                                 rot_noise_deg)))
    R = _rot([0.3, -1.0, 0.5], 0.7)
    return Trajectory(gt.timestamps, apply_similarity(P, R, np.array([1.0, -2.0, 0.5]), scale))


@pytest.fixture(scope="module")
def tum_pair(tmp_path_factory) -> tuple[Path, Path]:
    gt = Trajectory.load(dataset("gt_trajectories_only") / "tum_fr2_desk_groundtruth.txt")
    gt = gt.subset(np.arange(0, 2000))
    keep = np.concatenate(([True], np.diff(gt.timestamps) > 0))  # the file repeats one stamp
    gt = gt.subset(np.nonzero(keep)[0])
    d = tmp_path_factory.mktemp("evo")
    gt.to_tum(d / "gt.txt")
    perturb(gt, scale=0.6).to_tum(d / "est.txt")
    return d / "gt.txt", d / "est.txt"


def _evo_ape(ref, est, correct_scale: bool):
    e = copy.deepcopy(est)
    e.align(ref, correct_scale=correct_scale)
    m = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    m.process_data((ref, e))
    return m, e


@pytest.mark.parametrize("method", ["se3", "sim3"])
def test_ate_equals_evo_ape_tum(tum_pair, method):
    gt_f, est_f = tum_pair
    ref, est = sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(gt_f)),
                                           file_interface.read_tum_trajectory_file(str(est_f)))
    m, _ = _evo_ape(ref, est, correct_scale=(method == "sim3"))
    r, e = associate_trajectories(Trajectory.load(gt_f), Trajectory.load(est_f), by="time")
    ours = ate(r, e, method)
    stats = m.get_all_statistics()
    assert len(ours.errors) == len(m.error)
    assert np.abs(ours.errors - m.error).max() < 1e-6
    for k in ("rmse", "mean", "median", "max", "std"):
        assert getattr(ours.stats, k) == pytest.approx(stats[k], abs=1e-6)
    if method == "sim3":
        assert ours.alignment.scale == pytest.approx(1 / 0.6, rel=0.1)


@pytest.mark.parametrize("delta", [1, 10])
def test_rpe_matches_evo_rpe(tum_pair, delta):
    gt_f, est_f = tum_pair
    ref, est = sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(gt_f)),
                                           file_interface.read_tum_trajectory_file(str(est_f)))
    _, est_al = _evo_ape(ref, est, correct_scale=True)
    r, e = Trajectory.load(gt_f), Trajectory.load(est_f)
    aligned = ate(r, e, "sim3").aligned
    ours = rpe(r.poses, aligned, delta)
    for rel, mine in ((evo_metrics.PoseRelation.translation_part, ours.trans),
                      (evo_metrics.PoseRelation.rotation_angle_deg, ours.rot_deg)):
        m = evo_metrics.RPE(rel, delta=delta, delta_unit=evo_metrics.Unit.frames)
        m.process_data((ref, est_al))
        assert mine.rmse == pytest.approx(m.get_statistic(evo_metrics.StatisticsType.rmse),
                                          rel=1e-6, abs=1e-9)
        assert mine.count == len(m.error)


def test_ate_equals_evo_on_kitti_files(tmp_path: Path):
    gt = Trajectory.load(dataset("gt_trajectories_only") / "kitti_06_poses.txt")
    gt.to_kitti(tmp_path / "gt.txt")
    perturb(gt, seed=3, scale=2.0, drift=0.05).to_kitti(tmp_path / "est.txt")
    ref = file_interface.read_kitti_poses_file(str(tmp_path / "gt.txt"))
    est = file_interface.read_kitti_poses_file(str(tmp_path / "est.txt"))
    for method, sc in (("se3", False), ("sim3", True)):
        m, _ = _evo_ape(ref, est, sc)
        ours = ate(Trajectory.load(tmp_path / "gt.txt"), Trajectory.load(tmp_path / "est.txt"),
                   method)
        assert ours.rmse == pytest.approx(m.get_statistic(evo_metrics.StatisticsType.rmse),
                                          abs=1e-6)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 3))
    R = _rot([1, 2, 3], 1.1)
    y = 2.5 * x @ R.T + [1, 2, 3]
    R2, t2, s2 = umeyama(x, y)
    assert np.allclose(R2, R) and np.allclose(t2, [1, 2, 3]) and s2 == pytest.approx(2.5)
    R3, _, s3 = umeyama(x, y, with_scale=False)
    assert s3 == 1.0 and np.allclose(R3, R)
    with pytest.raises(VOError):
        umeyama(x[:1], y[:1])


def test_align_none_and_perfect():
    gt = Trajectory.load(dataset("gt_trajectories_only") / "kitti_06_poses.txt").subset(
        np.arange(200))
    res = ate(gt, gt, "none")
    assert res.rmse == 0.0
    est = perturb(gt, drift=0.0, rot_noise_deg=0.0, scale=3.0)
    assert ate(gt, est, "sim3").rmse < 1e-9
    assert ate(gt, est, "se3").rmse > 1.0
    assert ate(gt, est, "none").rmse > 10.0
    with pytest.raises(VOError, match="unknown alignment"):
        align(gt, est, "affine")
    with pytest.raises(VOError, match="associate"):
        ate(gt.poses, est.poses[:10])
    # Trajectories of different lengths are associated by time
    part = ate(gt, est.subset(np.arange(0, 200, 3)), "sim3")
    assert len(part.errors) == 67 and part.rmse < 1e-9


def test_rotation_angle_small_and_large():
    for a in (1e-7, 0.3, np.pi - 1e-3):
        assert rotation_angle(_rot([0, 1, 1], a))[0] == pytest.approx(a, rel=1e-6)


def test_kitti_metric_full_sequence():
    gt = Trajectory.load(dataset("gt_trajectories_only") / "kitti_06_poses.txt")
    assert kitti_errors(gt, gt).t_rel == pytest.approx(0.0, abs=1e-9)
    P = gt.poses.copy()
    P[:, :3, 3] *= 1.02
    k = kitti_errors(gt, P)
    assert k.lengths == (100, 200, 300, 400, 500, 600, 700, 800) and k.note == ""
    assert k.n_segments == sum(v[2] for v in k.per_length.values()) > 500
    assert 0 < k.t_rel < 2.0 and k.r_rel == pytest.approx(0, abs=1e-6)  # chord < path on curves
    # on a straight 1 km drive an estimate 2 % too long has t_rel 2 % (segment ends overshoot
    # the nominal length by < 0.5 m, as in the devkit)
    line = np.tile(np.eye(4), (2001, 1, 1))
    line[:, 2, 3] = 0.5 * np.arange(2001)
    long_ = line.copy()
    long_[:, 2, 3] *= 1.02
    k = kitti_errors(line, long_)
    assert k.t_rel == pytest.approx(2.0, rel=5e-3) and k.r_rel == 0.0
    # a yaw drift of 0.1 deg per frame gives a rotational error
    Q = gt.poses.copy()
    for i in range(len(Q)):
        Q[i, :3, :3] = Q[i, :3, :3] @ _rot([0, 1, 0], np.radians(0.001 * i))
    assert kitti_errors(gt, Q).r_rel > 0.05


def test_kitti_metric_short_sequence_scales_segments():
    gt = Trajectory.load(dataset("kitti06_vo") / "poses.txt")
    P = gt.poses.copy()
    P[:, :3, 3] *= 1.05
    k = kitti_errors(gt, P)
    assert "only 59.9 m" in k.note and k.lengths[0] == pytest.approx(5.99, abs=0.01)
    # straight drive, ~1.2 m per frame: segment ends overshoot the 6-48 m nominal lengths
    assert 5.0 < k.t_rel < 5.5 and k.n_segments > 100


def test_associate_by_time_and_evaluate():
    gt = Trajectory.load(dataset("gt_trajectories_only") / "kitti_06_poses.txt").subset(
        np.arange(300))
    gt = Trajectory(np.arange(300) * 0.1, gt.poses)
    est = perturb(gt, scale=0.5)
    # the estimate misses frames and its clock is 3 ms off
    keep = np.setdiff1d(np.arange(300), [5, 6, 7, 100, 250])
    est = Trajectory(est.timestamps[keep] + 0.003, est.poses[keep])
    r, e = associate_trajectories(gt, est, max_dt=0.02)
    assert len(r) == len(e) == 295
    assert np.allclose(r.timestamps + 0.003, e.timestamps)
    ev = evaluate(gt, est, "sim3", delta=1)
    assert ev.n_poses == 295 and ev.scale == pytest.approx(2.0, rel=0.05)
    assert ev.ate.rmse < 0.5 and np.isfinite(ev.kitti_t_rel) and ev.rpe_trans.count == 294
    d = ev.to_dict()
    assert d["ate"]["rmse"] == ev.ate.rmse
    with pytest.raises(VOError, match="match in time"):
        associate_trajectories(gt, Trajectory(est.timestamps + 100, est.poses))


@pytest.mark.parametrize("method,flag", [("se3", "-a"), ("sim3", "-as")])
def test_ate_equals_evo_ape_cli(tum_pair, tmp_path: Path, method: str, flag: str):
    """The evo_ape command itself (not only its Python API), run on the same files."""
    import json
    import os
    import subprocess
    import sys
    import zipfile

    exe = Path(sys.executable).with_name("evo_ape")
    if not exe.exists():
        pytest.skip("evo_ape command not installed")
    gt_f, est_f = tum_pair
    out = tmp_path / "res.zip"
    env = {**os.environ, "HOME": str(tmp_path)}  # evo writes ~/.evo/settings.json
    subprocess.run([str(exe), "tum", str(gt_f), str(est_f), flag, "--save_results", str(out),
                    "--no_warnings"], check=True, capture_output=True, env=env, timeout=120)
    with zipfile.ZipFile(out) as z:
        stats = json.loads(z.read("stats.json"))
    ours = ate(*associate_trajectories(Trajectory.load(gt_f), Trajectory.load(est_f)), method)
    for k in ("rmse", "mean", "median", "max", "min", "std"):
        assert getattr(ours.stats, k) == pytest.approx(stats[k], abs=1e-6), k

"""Two-view geometry, PnP, triangulation, bundle adjustment and the ground plane on synthetic
scenes with known truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vo.ba import BAProblem, bundle_adjust
from vo.camera import PinholeCamera
from vo.ground import apply_frame_scales, ground_height, smooth_scales
from vo.pose import (
    inv_T,
    make_T,
    project,
    relative_pose,
    rotation_parallax,
    scaled_motion,
    solve_pnp,
    triangulate,
)
from vo.trajectory import Trajectory

K = np.array([[700.0, 0, 600], [0, 700.0, 180], [0, 0, 1]])


def _scene(n: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack((rng.uniform(-15, 15, n), rng.uniform(-3, 2, n), rng.uniform(5, 40, n)))


def _rot(deg_xyz) -> np.ndarray:
    return cv2.Rodrigues(np.deg2rad(np.asarray(deg_xyz, float)).reshape(3, 1))[0]


def _angle_deg(Ra, Rb) -> float:
    return float(np.rad2deg(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0])))


def _views(T2, X, noise=0.3, seed=1, outliers=0.0):
    rng = np.random.default_rng(seed)
    p1, _ = project(np.eye(4), X, K)
    p2, _ = project(T2, X, K)
    p1 = p1 + rng.normal(0, noise, p1.shape)
    p2 = p2 + rng.normal(0, noise, p2.shape)
    k = int(outliers * len(X))
    if k:
        p2[:k] = rng.uniform([0, 0], [1200, 370], size=(k, 2))
    return p1, p2


@pytest.mark.parametrize("method", ["magsac", "ransac"])
def test_relative_pose_forward_motion_with_outliers(method):
    X = _scene()
    R = _rot([0.5, 2.0, 0.3])
    C = np.array([0.1, -0.02, 1.2])                      # camera 2 centre: 1.2 m forward
    T2 = make_T(R, -R @ C)
    p1, p2 = _views(T2, X, outliers=0.2)
    rel = relative_pose(p1, p2, K, method, threshold=1.0)
    assert rel.kind == "ok"
    assert _angle_deg(rel.R, R) < 0.1
    t_true = (-R @ C) / np.linalg.norm(C)
    assert np.degrees(np.arccos(np.clip(rel.t @ t_true, -1, 1))) < 2.0
    assert rel.inliers[:60].mean() < 0.1 and rel.inliers[60:].mean() > 0.9


def test_pure_rotation_keeps_rotation_and_invents_no_translation():
    X = _scene(seed=3)
    R = _rot([1.5, -3.0, 2.0])
    p1, p2 = _views(make_T(R, np.zeros(3)), X, noise=0.3)
    rel = relative_pose(p1, p2, K, "magsac", 1.0, min_parallax_px=2.0)
    assert rel.kind == "rotation"
    assert np.all(rel.t == 0)
    assert _angle_deg(rel.R, R) < 0.05
    assert np.median(rotation_parallax(p1, p2, rel.R, K)) < 1.0


def test_too_few_points_fail_cleanly():
    rel = relative_pose(np.zeros((5, 2)), np.zeros((5, 2)), K)
    assert rel.kind == "failed" and rel.n_inliers == 0


def test_triangulate_and_pnp():
    X = _scene(seed=4)
    R = _rot([0.2, 1.0, 0.0])
    T2 = make_T(R, -R @ np.array([0.0, 0.0, 1.5]))
    p1, p2 = _views(T2, X, noise=0.2)
    Xt, ok = triangulate(np.eye(4), T2, p1, p2, K, max_reproj_px=2.0, min_angle_deg=0.5)
    assert ok.mean() > 0.8
    rel_err = np.linalg.norm(Xt[ok] - X[ok], axis=1) / np.linalg.norm(X[ok], axis=1)
    assert np.median(rel_err) < 0.01
    # points seen with tiny ray angles are rejected
    far = np.array([[0.0, 0.0, 5000.0]])
    _, ok_far = triangulate(np.eye(4), T2, *(project(T, far, K)[0] for T in (np.eye(4), T2)), K)
    assert not ok_far.any()
    # PnP from the triangulated points, with 25 % gross outliers
    T3 = make_T(_rot([0.0, 3.0, 0.5]), np.array([0.3, 0.0, -3.0]))
    uv3, _ = project(T3, X, K)
    uv3 += np.random.default_rng(7).normal(0, 0.3, uv3.shape)
    uv3[:75] = np.random.default_rng(8).uniform([0, 0], [1200, 370], (75, 2))
    res = solve_pnp(X, uv3, K, threshold=2.0)
    assert res.ok and res.inliers[75:].mean() > 0.95 and res.inliers[:75].mean() < 0.1
    assert _angle_deg(res.T_cw[:3, :3], T3[:3, :3]) < 0.05
    assert np.linalg.norm(inv_T(res.T_cw)[:3, 3] - inv_T(T3)[:3, 3]) < 0.02


def test_bundle_adjustment_reduces_error_and_keeps_fixed_poses():
    rng = np.random.default_rng(0)
    X = _scene(200, seed=9)
    poses = [make_T(_rot([0, 0.5 * k, 0]), -np.array([0, 0, 1.0 * k])) for k in range(5)]
    cam, pt, uv = [], [], []
    for c, T in enumerate(poses):
        u, z = project(T, X, K)
        vis = z > 0
        cam += [c] * int(vis.sum())
        pt += list(np.flatnonzero(vis))
        uv.append(u[vis] + rng.normal(0, 0.5, (int(vis.sum()), 2)))
    uv = np.vstack(uv)
    noisy_poses = np.stack(poses).copy()
    for c in (2, 3, 4):
        noisy_poses[c] = make_T(_rot(rng.normal(0, 0.3, 3)), rng.normal(0, 0.05, 3)) @ poses[c]
    noisy_X = X + rng.normal(0, 0.2, X.shape)
    fixed = np.array([True, True, False, False, False])
    prob = BAProblem(noisy_poses, fixed, noisy_X, np.array(cam), np.array(pt), uv)
    res = bundle_adjust(prob, K, iterations=10, huber_px=2.0)
    assert res.cost < 0.05 * res.cost0
    assert np.median(res.errors) < 0.8                     # ~ the 0.5 px noise
    np.testing.assert_array_equal(res.poses[:2], noisy_poses[:2])
    for c in (2, 3, 4):
        assert np.linalg.norm(inv_T(res.poses[c])[:3, 3] - inv_T(poses[c])[:3, 3]) < 0.03
    # a soft translation prior (vo.ba.with_translation_prior): at sigma 1e-4 the cameras it
    # holds stay at the prior; none given (NaN rows) leaves the solution as without it
    import dataclasses

    prior = noisy_poses[:, :3, 3].copy()
    prior[4] = np.nan
    held = bundle_adjust(dataclasses.replace(prob, prior_t=prior, prior_sigma=1e-4), K,
                         iterations=10, huber_px=2.0)
    for c in (2, 3):
        assert np.linalg.norm(held.poses[c, :3, 3] - prior[c]) < 1e-3
    # measured 0.021 (start 0.084)
    assert np.linalg.norm(inv_T(held.poses[4])[:3, 3] - inv_T(poses[4])[:3, 3]) < 0.05
    none = np.full_like(prior, np.nan)
    same = bundle_adjust(dataclasses.replace(prob, prior_t=none, prior_sigma=1.0), K,
                         iterations=10, huber_px=2.0)
    np.testing.assert_array_equal(same.poses, res.poses)


def test_ground_height_and_scale_smoothing():
    rng = np.random.default_rng(2)
    h_true = 1.65
    n = 200
    # road points in front of a camera pitched down by 2 degrees, plus clutter above the road
    g = np.column_stack((rng.uniform(-4, 4, n), np.full(n, h_true), rng.uniform(4, 25, n)))
    clutter = np.column_stack((rng.uniform(-8, 8, 80), rng.uniform(-3, 1.2, 80),
                               rng.uniform(4, 25, 80)))
    R = _rot([-2.0, 0, 0])
    P = np.vstack((g, clutter)) @ R.T + rng.normal(0, 0.01, (n + 80, 3))
    cam = PinholeCamera(700, 700, 600, 180, 1226, 370)
    uv = cam.project(P)
    vis = (uv[:, 0] >= 0) & (uv[:, 0] < 1226) & (uv[:, 1] >= 0) & (uv[:, 1] < 370)
    h = ground_height(P[vis] * 3.0, uv[vis], cam.size, cam.cx, cam.cy)  # map units: 3 per m
    assert h is not None and abs(h / 3.0 - h_true) < 0.03
    assert ground_height(P[:5], uv[:5], cam.size, cam.cx, cam.cy) is None
    # scale smoothing rejects a wild keyframe and rescales the motion
    sc = smooth_scales(np.array([0, 5, 10, 15]), np.array([2.0, 2.02, 9.0, 1.98]), 20)
    assert np.allclose(sc, 2.0, atol=0.03)
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 2, 3] = np.arange(20) * 0.5
    out = apply_frame_scales(Trajectory(np.arange(20.0), poses), sc)
    assert abs(out.path_length() - 2.0 * 9.5) < 0.5


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
       st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3), st.floats(0.0, 5.0))
def test_scaled_motion_is_constant_velocity(w, t, r):
    R = cv2.Rodrigues(np.array(w).reshape(3, 1))[0]
    T = make_T(R, np.array(t))
    np.testing.assert_allclose(scaled_motion(T, 1.0), T, atol=1e-9)
    np.testing.assert_allclose(scaled_motion(T, 0.0), np.eye(4), atol=1e-12)
    # a pure rotation taken twice is the rotation applied twice; translations scale linearly
    Rot = make_T(R, np.zeros(3))
    np.testing.assert_allclose(scaled_motion(Rot, 2.0), Rot @ Rot, atol=1e-9)
    np.testing.assert_allclose(scaled_motion(make_T(np.eye(3), np.array(t)), r)[:3, 3],
                               r * np.array(t), atol=1e-12)
    assert abs(np.linalg.det(scaled_motion(T, r)[:3, :3]) - 1.0) < 1e-9


def test_two_view_refinement_takes_rotation_from_matches_and_length_from_points():
    """A frame 0.27 m ahead with 160 matches to the reference view but only 12 map points
    (2 of them a metre off): from a start 0.25 deg off in rotation and 55 % off in position,
    the joint refinement (reprojection + Sampson terms) recovers the pose; the map points alone
    are too few within the gate to move it. Over seeds 0-19: rotation error max 0.088 deg
    (mean 0.040), centre error max 22 % of the step (mean 10 %), 8-10 map-point inliers."""
    from vo.pose import refine_pose, refine_pose_two_view

    for seed in range(5):
        rng = np.random.default_rng(seed)
        Xw = _scene(300, seed)
        T_true = make_T(_rot([0.3, 1.2, 0.1]), [0.02, 0.0, -0.27])
        u1, z1 = project(np.eye(4), Xw, K)
        u2, z2 = project(T_true, Xw, K)
        ok = (z1 > 0) & (z2 > 0)
        for u in (u1, u2):
            ok &= (u[:, 0] > 0) & (u[:, 0] < 1200) & (u[:, 1] > 0) & (u[:, 1] < 370)
        idx = np.flatnonzero(ok)[:160]
        p1 = u1[idx] + rng.normal(0, 0.5, (len(idx), 2))
        p2 = u2[idx] + rng.normal(0, 0.5, (len(idx), 2))
        X = Xw[idx[:12]] + rng.normal(0, 0.02, (12, 3))
        X[:2] += [1.0, 0.5, 0.0]
        T0 = make_T(_rot([0.0, 0.25, 0.0]) @ T_true[:3, :3], T_true[:3, 3] * 1.5 + [0.05, 0, 0])
        c_true = inv_T(T_true)[:3, 3]
        out = refine_pose_two_view(T0, X, p2[:12], np.eye(4), p1, p2, K, 2.0, 8)
        assert out is not None
        T, inl = out
        assert _angle_deg(T[:3, :3], T_true[:3, :3]) < 0.18
        assert np.linalg.norm(inv_T(T)[:3, 3] - c_true) < 0.45 * np.linalg.norm(c_true)
        assert 8 <= inl.sum() <= 10 and not inl[:2].any()
        T_pnp, _ = refine_pose(T0, X, p2[:12], K, 2.0)
        assert np.allclose(T_pnp, T0)          # without the matches: nothing to go on
        # too few map points agree: no pose
        assert refine_pose_two_view(T0, X[:7], p2[:7], np.eye(4), p1, p2, K, 2.0, 8) is None

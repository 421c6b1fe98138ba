"""Renderer: determinism, ground-truth pose consistency (essential matrix), place distinctness."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.vo.sim_helpers import rel_rotation_deg, scene
from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sim.rig import CameraSpec, make_rig


def test_same_seed_same_pixels_other_seed_differs():
    a = scene(seed=1).render(5, "centre")
    b = scene(seed=1).render(5, "centre")
    assert a.shape == (480, 848, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    # a scene built afresh (new renderer, same cached world) gives the same pixels too
    from vo.sim.scene import make_scene

    c = make_scene(laps=1, seed=1, nuisances="none", fps=10, speed=4,
                   cameras="centre").render(5, "centre")
    assert np.array_equal(a, c)
    d = scene(seed=2).render(5, "centre")
    assert np.mean(np.abs(a.astype(int) - d)) > 5


def test_default_nuisances_deterministic():
    sc = scene(nuisances="default")
    assert np.array_equal(sc.render(7, "left"), sc.render(7, "left"))
    assert np.array_equal(sc.render(7, "centre"), sc.render(7, "centre"))


def _pose_error(sc, i: int, j: int) -> tuple[float, float, float]:
    a = cv2.cvtColor(sc.render(i, "centre"), cv2.COLOR_BGR2GRAY)
    b = cv2.cvtColor(sc.render(j, "centre"), cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create(3000)
    ka, da = sift.detectAndCompute(a, None)
    kb, db = sift.detectAndCompute(b, None)
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [p[0] for p in m if len(p) == 2 and p[0].distance < 0.7 * p[1].distance]
    pa = np.float64([ka[g.queryIdx].pt for g in good])
    pb = np.float64([kb[g.trainIdx].pt for g in good])
    K = sc.spec("centre").camera.K
    E, inl = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, 0.5)
    _, R, t, _ = cv2.recoverPose(E, pa, pb, K, mask=inl)
    Ta, Tb = sc.camera_poses("centre")[i], sc.camera_poses("centre")[j]
    R_gt = Tb[:3, :3].T @ Ta[:3, :3]
    t_gt = Tb[:3, :3].T @ (Ta[:3, 3] - Tb[:3, 3])
    t_gt /= np.linalg.norm(t_gt)
    ang_t = np.degrees(np.arccos(np.clip(float(t.ravel() @ t_gt), -1, 1)))
    return rel_rotation_deg(R, R_gt), ang_t, rel_rotation_deg(R_gt, np.eye(3))


@pytest.mark.parametrize("i,j", [(2, 3), (30, 32)])  # a straight, and the first bend
def test_essential_matrix_agrees_with_groundtruth(i, j):
    sc = scene(nuisances="default")  # with vibration: the shaken pose is in the ground truth
    err_r, err_t, rot = _pose_error(sc, i, j)
    assert err_r < 0.5, (err_r, rot)
    assert err_t < 5.0


def _orb_matches(a: np.ndarray, b: np.ndarray) -> int:
    orb = cv2.ORB_create(1500)
    ga, gb = (cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) for x in (a, b))
    ka, da = orb.detectAndCompute(ga, None)
    kb, db = orb.detectAndCompute(gb, None)
    m = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [p[0] for p in m if len(p) == 2 and p[0].distance < 0.75 * p[1].distance]
    if len(good) < 8:
        return len(good)
    pa = np.float32([ka[g.queryIdx].pt for g in good])
    pb = np.float32([kb[g.trainIdx].pt for g in good])
    _, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 2.0, 0.99)
    return 0 if inl is None else int(inl.sum())


def test_place_distinct_and_same_on_every_lap():
    sc = scene(nuisances="default", laps=2)
    rv = sc.revisits()
    assert rv, "a two-lap drive must revisit places"
    lap = len(sc.drive) // 2
    i, j, dist = next(r for r in rv if r[0] > lap + 20)
    assert dist < 0.3
    same = _orb_matches(sc.render(i, "centre"), sc.render(j, "centre"))
    other = _orb_matches(sc.render(i, "centre"), sc.render((j + lap // 2) % lap, "centre"))
    other2 = _orb_matches(sc.render(i, "centre"), sc.render((j + lap // 4) % lap, "centre"))
    assert same > 100, same
    assert max(other, other2) < same / 5, (same, other, other2)


def test_bad_cameras():
    with pytest.raises(VOError):
        PinholeCamera(0.0, 500.0, 100, 100, 200, 200)
    cam = PinholeCamera(500.0, 500.0, 423.5, 239.5, 848, 480)
    with pytest.raises(VOError, match="horizon"):
        CameraSpec("centre", cam, 0.2, 0.0, 0.19, pitch_deg=60.0).validate()
    with pytest.raises(VOError, match="ground"):
        CameraSpec("left", cam, 0.2, 0.0, 0.19, pitch_deg=-60.0).validate()
    with pytest.raises(VOError):
        CameraSpec("centre", cam, 0.2, 0.0, -0.1).validate()
    with pytest.raises(VOError, match="preset"):
        make_rig("bus")
    with pytest.raises(VOError, match="camera"):
        make_rig("kart", ("roof",))

"""mapping.loops' Sim(3) fit of a loop (adaptive 3-point RANSAC + robust Gauss-Newton refinement
on the reprojection errors in both images) on synthetic correspondences with known truth.

Measured over seeds 0-19 (120 points 4-30 m deep, 5 % depth noise on both point sets, 0.5 px
pixel noise, 20 % of the matches wrong by up to 40 px): rotation error median 0.050 deg, max
0.22 deg; scale error median 1.0 %, max 4.0 %; translation error max 0.077 m; at most 1 wrong
match kept; at least 67 % of the right ones kept. The bounds are twice those."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mapping.loops import _project, similarity_ransac

K = np.array([[500.0, 0, 424], [0, 500.0, 240], [0, 0, 1]])


def _case(seed: int):
    rng = np.random.default_rng(seed)
    Pb = rng.uniform([-5, -2, 4], [5, 2, 30], (120, 3))
    R = Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix()
    t = rng.normal(0, 0.5, 3)
    s = float(np.exp(rng.normal(0, 0.3)))
    Pa = s * Pb @ R.T + t
    keep = Pa[:, 2] > 1
    Pa, Pb = Pa[keep], Pb[keep]
    n = len(Pa)
    xa = _project(K, Pa) + rng.normal(0, 0.5, (n, 2))
    xb = _project(K, Pb) + rng.normal(0, 0.5, (n, 2))
    m = n // 5
    xa[:m] += rng.uniform(-40, 40, (m, 2))
    noisy_a = Pa * (1 + rng.normal(0, 0.05, (n, 1)))
    noisy_b = Pb * (1 + rng.normal(0, 0.05, (n, 1)))
    return noisy_a, noisy_b, xa, xb, (R, t, s), m


def test_similarity_fit_recovers_the_truth_and_drops_wrong_matches():
    rot, scale, trans, kept_wrong, kept_right = [], [], [], [], []
    for seed in range(20):
        Pa, Pb, xa, xb, (Rt, tt, st), m = _case(seed)
        R, t, s, inl = similarity_ransac(Pa, Pb, xa, xb, K, 3.0, seed=seed)
        rot.append(np.rad2deg(np.linalg.norm(Rotation.from_matrix(Rt.T @ R).as_rotvec())))
        scale.append(abs(s / st - 1))
        trans.append(np.linalg.norm(t - tt))
        kept_wrong.append(int(inl[:m].sum()))
        kept_right.append(float(inl[m:].mean()))
    assert max(rot) < 0.45 and np.median(rot) < 0.1, rot
    assert max(scale) < 0.08 and np.median(scale) < 0.02, scale
    assert max(trans) < 0.16, trans
    assert max(kept_wrong) <= 2, kept_wrong
    assert min(kept_right) > 0.33, kept_right

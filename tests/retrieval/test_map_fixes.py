"""The map's verified positions handed from ``--map`` to ``--loop-closure`` (position priors)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mapping.odometry_ext import keyframe_fixes
from retrieval.odometry_ext import MIN_FIX_SIGMA_M, map_fixes


def _poses(xyz: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    return T


def test_fixes_take_their_sigma_from_the_residuals_and_drop_wrong_retrievals():
    rng = np.random.default_rng(0)
    traj = np.c_[np.arange(100.0), np.zeros(100), np.zeros(100)]
    rows = np.arange(0, 100, 2)
    pos = traj[rows] + rng.normal(0.0, 0.3, (len(rows), 3))
    pos[7] += [25.0, 0.0, 0.0]                       # a wrong retrieval, 25 m off
    fixes, sigma = map_fixes(rows, pos, _poses(traj))
    # the median distance of 3-D errors of 0.3 m per axis is ~0.46 m (1.54 sigma)
    assert 0.35 < sigma < 0.6, sigma
    assert rows[7] not in fixes.rows and len(fixes.rows) >= len(rows) - 3
    assert np.all(fixes.sigma == sigma) and fixes.xyz.shape == (len(fixes.rows), 3)
    exact, s0 = map_fixes(rows, traj[rows], _poses(traj))
    assert s0 == MIN_FIX_SIGMA_M and len(exact.rows) == len(rows)


def test_keyframe_fixes_keep_the_keyframe_rows_only():
    snap = SimpleNamespace(keyframes=[SimpleNamespace(frame=f) for f in (0, 5, 10, 15)])
    fixes = SimpleNamespace(rows=np.array([0, 3, 10, 15]), xyz=np.arange(12.0).reshape(4, 3),
                            sigma=np.full(4, 0.1))
    idx, xyz, sig = keyframe_fixes(snap, fixes)
    assert idx.tolist() == [0, 2, 3] and xyz[:, 0].tolist() == [0.0, 6.0, 9.0]
    assert sig.tolist() == [0.1, 0.1, 0.1]
    two = SimpleNamespace(rows=np.array([0, 5]), xyz=np.zeros((2, 3)), sigma=np.ones(2))
    assert keyframe_fixes(snap, two) is None and keyframe_fixes(snap, None) is None

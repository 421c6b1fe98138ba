"""The real KITTI 00 ground truth (4541 poses, several loops) as a pose graph: seeded drift of
0.15 deg and 2 cm per step (per axis), loop factors at true revisits within 2 m (every 5th frame,
149 loops), plus wrong loops (10 % and 50 % of the true ones). Cauchy holds, Huber does not.

Measured (`mapping.graphsim.drift_graph`, MapConfig defaults: Cauchy, two passes), seeds 1-5:
ATE (SE(3)-aligned) 18.8 / 25.4 / 33.3 / 37.4 / 33.4 m -> 2.50 / 2.75 / 3.35 / 2.66 / 3.02 m,
i.e. 86.7 / 89.2 / 89.9 / 92.9 / 91.0 % lower, the same with 10 % and with 50 % wrong loops; every
wrong loop down-weighted (weight < 0.5) and rejected, no true loop down-weighted (lowest true-loop
weight 0.72). One Cauchy pass without the rejection: 2.5-3.8 m (seed 1 with 50 % wrong: 3.75 m,
80 %). Huber, one pass: 175-192 m on all ten graphs. CPU per Cauchy solve 0.56-0.62 s on the
shared 2-core machine (load ~6; 0.9-1.0 s at load ~9 before the solver work of bench/
posegraph_bench.py), same figures to 1e-4 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapping.config import MapConfig
from mapping.graphsim import drift_graph
from mapping.posegraph import optimise
from tests.conftest import dataset
from vo.evaluate import ate
from vo.trajectory import Trajectory


@pytest.fixture(scope="module")
def kitti00() -> np.ndarray:
    f = dataset("gt_trajectories_only") / "kitti_00_poses.txt"
    return Trajectory.from_kitti(f).poses


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("wrong", [0.1, 0.5])
def test_cauchy_closes_kitti00_and_rejects_wrong_loops(kitti00, seed, wrong):
    d = drift_graph(kitti00, seed=seed, wrong_fraction=wrong)
    assert len(kitti00) == 4541 and d.n_true_loops == 149
    n_wrong = d.graph.n_loops - d.n_true_loops
    assert n_wrong == round(wrong * 149)
    res = optimise(d.graph, MapConfig())
    before = ate(kitti00, d.graph.poses, "se3").rmse
    after = ate(kitti00, res.poses, "se3").rmse
    # seeds 1, 2 are the two lowest reductions of seeds 1-5 (86.7 %, 89.2 %; see the docstring)
    assert before > 15.0
    assert after < 0.15 * before, (before, after)          # the issue's >= 85 %
    assert after < 3.5                                      # measured 2.50 / 2.75 m
    lr = res.loops
    nt = d.n_true_loops
    assert lr.downweighted[nt:].all()                       # every wrong loop down-weighted
    assert lr.rejected[nt:].all()
    assert not lr.downweighted[:nt].any()                   # no true loop lost
    assert lr.weight[:nt].min() > 0.6                       # measured 0.716 / 0.725
    assert np.median(lr.residual_after[:nt]) < np.median(lr.residual_before[:nt])


@pytest.mark.slow
def test_huber_does_not_hold(kitti00):
    """The same graph with a Huber kernel (one pass, as a plain LM would run it) ends far off."""
    d = drift_graph(kitti00, seed=1, wrong_fraction=0.1)
    res = optimise(d.graph, MapConfig(reject_downweighted=False), robust="huber")
    after = ate(kitti00, res.poses, "se3").rmse
    assert after > 100.0                                    # measured 175-192 m on 10 graphs


@pytest.mark.slow
def test_isam2_matches_batch_on_the_first_loop(kitti00):
    """Frames 0-1700 (the first revisit: ~1560 comes back to ~114), fed vertex by vertex to
    ISAM2 as a live run would, end where the batch solve ends."""
    d = drift_graph(kitti00[:1700], seed=3, wrong_fraction=0.1)
    assert d.n_true_loops > 10
    batch = optimise(d.graph, MapConfig(reject_downweighted=False))
    inc = optimise(d.graph, MapConfig(), method="isam2")
    a_b = ate(kitti00[:1700], batch.poses, "se3").rmse
    a_i = ate(kitti00[:1700], inc.poses, "se3").rmse
    a_0 = ate(kitti00[:1700], d.graph.poses, "se3").rmse
    assert a_i < 0.3 * a_0
    assert abs(a_i - a_b) < 0.1 * a_b + 0.05, (a_0, a_b, a_i)
    assert inc.loops.downweighted[d.n_true_loops:].all()

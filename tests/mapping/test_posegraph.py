"""mapping.posegraph on small graphs: Sim(3) conventions (property tests), scale drift closed by
Similarity3 but not by Pose3, GNC and ISAM2 against the batch solve, and graph validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mapping import MapError
from mapping.config import MapConfig
from mapping.incremental import IncrementalPoseGraph
from mapping.posegraph import (
    PoseGraph,
    chain_graph,
    from_gtsam_value,
    information,
    optimise,
    relative,
    to_gtsam_value,
)
from vo.evaluate import ate

finite = st.floats(-10, 10, allow_nan=False)


def _pose(rv, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rv)).as_matrix()
    T[:3, 3] = t
    return T


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(finite, min_size=3,
       max_size=3), st.floats(0.05, 20), st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.lists(finite, min_size=3, max_size=3), st.floats(0.05, 20))
def test_sim3_conventions(rva, ta, sa, rvb, tb, sb):
    """GTSAM's Similarity3 stores [R t'; 0 1/s]; ours is [s R, t; 0 1]: the round trip is exact
    and relative() is inv(X_a) X_b in both."""
    import gtsam

    Ta, Tb = _pose(rva, ta), _pose(rvb, tb)
    for T, s in ((Ta, sa), (Tb, sb)):
        back, s2 = from_gtsam_value(to_gtsam_value(T, s, True), True)
        np.testing.assert_allclose(back, T, atol=1e-9 * max(1, np.abs(T).max()))
        assert s2 == pytest.approx(s)
    Tab, sab = relative(Ta, Tb, sa, sb)
    xa, xb = to_gtsam_value(Ta, sa, True), to_gtsam_value(Tb, sb, True)
    z, sz = from_gtsam_value(xa.between(xb), True)
    np.testing.assert_allclose(z, Tab, atol=1e-7 * max(1, np.abs(Tab).max()))
    assert sz == pytest.approx(sab)
    # composing back: X_a * rel = X_b
    Sa = np.diag([sa, sa, sa, 1.0]) @ np.eye(4)
    Sa[:3, :3] = sa * Ta[:3, :3]
    Sa[:3, 3] = Ta[:3, 3]
    R = np.eye(4)
    R[:3, :3] = sab * Tab[:3, :3]
    R[:3, 3] = Tab[:3, 3]
    Sb = Sa @ R
    np.testing.assert_allclose(Sb[:3, 3], Tb[:3, 3], atol=1e-7 * max(1, np.abs(Tb).max()))
    assert gtsam.Similarity3.Logmap(xa.between(xa)).shape == (7,)


def _ring(n: int = 80, r: float = 10.0) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.array([_pose([0, -a, 0], [r * np.cos(a), 0, r * np.sin(a)]) for a in th])


def _scale_drifted(truth: np.ndarray, growth: float) -> np.ndarray:
    """The ring as a monocular VO would drift: each step's translation grows by ``growth``."""
    out = [truth[0]]
    for k in range(1, len(truth)):
        rel, _ = relative(truth[k - 1], truth[k])
        rel[:3, 3] *= growth ** k
        out.append(out[-1] @ rel)
    return np.array(out)


def _drift_graphs(growth: float):
    truth = _ring()
    drifted = _scale_drifted(truth, growth)
    n = len(truth)
    # the loop measures the true last -> first motion in the last vertex's (drifted) units,
    # which are inflated by growth^(n-1): s_first / s_last = growth^(n-1)
    Tl, _ = relative(truth[n - 1], truth[0])
    s_last = growth ** (n - 1)
    Tl[:3, 3] *= s_last
    g3 = chain_graph(drifted, np.array([[n - 1, 0]]), Tl[None], np.array([s_last]), sim3=True)
    g6 = chain_graph(drifted, np.array([[n - 1, 0]]), Tl[None], sim3=False)
    return truth, drifted, g3, g6


def test_sim3_graph_closes_scale_drift_pose3_cannot():
    truth, drifted, g3, g6 = _drift_graphs(1.003)     # 0.3 % per step: 27 % over the ring
    a0 = ate(truth, drifted, "sim3").rmse
    a3 = ate(truth, optimise(g3).poses, "sim3").rmse
    a6 = ate(truth, optimise(g6).poses, "sim3").rmse
    # measured (deterministic): 0.576 m drifted, Sim(3) graph 0.0147 m, Pose3 graph 0.576 m
    assert a0 > 0.5 and a3 < 0.05 * a0 and a6 > 0.9 * a0, (a0, a3, a6)


def test_cauchy_gives_up_a_lone_loop_far_outside_its_noise_model():
    """The limit of the kernel, measured: 1 % scale drift per step (2.2x over the ring) puts the
    single loop 192 sigmas off; Cauchy rejects it (1.875 m stays 1.875 m) where a plain
    Gaussian loop closes it (0.043 m). MapConfig(robust="none") is the switch for such runs."""
    truth, drifted, g3, _ = _drift_graphs(1.01)
    a0 = ate(truth, drifted, "sim3").rmse
    rc = optimise(g3)
    rn = optimise(g3, robust="none")
    assert rc.loops.residual_before[0] > 100 and rc.loops.rejected[0]
    assert ate(truth, rc.poses, "sim3").rmse > 0.9 * a0
    assert ate(truth, rn.poses, "sim3").rmse < 0.05 * a0


def _noisy_ring_with_loops(seed: int, n_wrong: int):
    rng = np.random.default_rng(seed)
    truth = _ring(120, 20.0)
    n = len(truth)
    noisy = [truth[0]]
    for k in range(1, n):
        rel, _ = relative(truth[k - 1], truth[k])
        noisy.append(noisy[-1] @ rel @ _pose(rng.normal(0, np.deg2rad(0.3), 3),
                                             rng.normal(0, 0.03, 3)))
    loops = [(k, k + 60) for k in range(0, 60, 6)]     # opposite sides: both see the centre
    lT = [relative(truth[a], truth[b])[0] for a, b in loops]
    for _ in range(n_wrong):
        a, b = sorted(int(x) for x in rng.choice(n, 2, replace=False))
        loops.append((a, b))
        lT.append(_pose([0, 0, 0], rng.normal(0, 1.0, 3)))
    info = information(np.deg2rad(0.3), 0.03, None)      # the noise model of the data
    return truth, chain_graph(np.array(noisy), np.array(loops), np.array(lT), odom_info=info,
                              loop_info=info)


@pytest.mark.parametrize("method", ["lm", "gnc", "isam2"])
def test_wrong_loops_are_downweighted_by_every_method(method):
    truth, g = _noisy_ring_with_loops(seed=4, n_wrong=5)
    res = optimise(g, MapConfig(), method=method)
    lr = res.loops
    assert lr.downweighted[10:].all(), lr.weight
    assert not lr.downweighted[:10].any(), lr.weight
    before = ate(truth, g.poses, "se3").rmse
    after = ate(truth, res.poses, "se3").rmse
    assert after < 0.5 * before, (before, after)


def test_incremental_api_matches_batch():
    truth, g = _noisy_ring_with_loops(seed=2, n_wrong=0)
    inc = IncrementalPoseGraph(sim3=False)
    inc.add_vertex(g.poses[0])
    odo = ~g.edge_loop
    for e in np.flatnonzero(odo):
        inc.add_vertex(g.poses[g.edge_j[e]], odom_T=g.edge_T[e], info=g.edge_info[e])
        inc.update()
    for e in np.flatnonzero(g.edge_loop):
        inc.add_edge(int(g.edge_i[e]), int(g.edge_j[e]), g.edge_T[e], 1.0, g.edge_info[e])
    inc.update(extra_iterations=5)
    est = inc.estimate()
    P = np.array([est.atPose3(k).matrix() for k in range(len(g.ids))])
    batch = optimise(g, MapConfig()).poses
    assert np.abs(P[:, :3, 3] - batch[:, :3, 3]).max() < 0.01


def _tiny(**over) -> dict:
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0, 1, 2]
    T = np.eye(4)
    T[0, 3] = 1
    kw = dict(ids=np.arange(3), poses=poses, scales=np.ones(3), edge_i=np.array([0, 1]),
              edge_j=np.array([1, 2]), edge_T=np.stack([T, T]), edge_s=np.ones(2),
              edge_info=np.stack([information(0.01, 0.01, None)] * 2),
              edge_loop=np.zeros(2, dtype=bool), sim3=False)
    kw.update(over)
    return kw


def test_validation_messages():
    PoseGraph(**_tiny())
    bad_pose = _tiny()["poses"].copy()
    bad_pose[1, 0, 3] = np.nan
    info = _tiny()["edge_info"].copy()
    info[1, 0, 0] = -1.0
    cases = [
        (dict(poses=bad_pose), "vertex pose of vertex 1 is not finite"),
        (dict(edge_info=info), "edge 1-2 is not positive definite"),
        (dict(edge_i=np.array([0]), edge_j=np.array([1]), edge_T=_tiny()["edge_T"][:1],
              edge_s=np.ones(1), edge_info=_tiny()["edge_info"][:1],
              edge_loop=np.zeros(1, bool)), "2 disconnected components"),
        (dict(edge_j=np.array([1, 5])), "does not exist"),
        (dict(edge_j=np.array([1, 1]), edge_i=np.array([0, 1])), "to itself"),
        (dict(ids=np.array([0, 0, 1])), "duplicate"),
        (dict(edge_s=np.array([1.0, -1.0])), "positive"),
    ]
    for over, msg in cases:
        with pytest.raises(MapError, match=msg):
            PoseGraph(**_tiny(**over))
    with pytest.raises(MapError, match="unknown optimiser"):
        optimise(PoseGraph(**_tiny()), method="dogleg")
    with pytest.raises(MapError):
        MapConfig(robust="tukey")


@pytest.mark.parametrize("sim3", [True, False])
def test_position_priors_pin_the_graph_to_the_map(sim3):
    """Position priors (a geo-tagged map's positions) on 4 of 80 vertices, no loop: the drifted
    ring is pulled onto the map in absolute terms (no alignment)."""
    import dataclasses

    truth, drifted, g3, g6 = _drift_graphs(1.003)
    g = g3 if sim3 else g6
    idx = np.array([0, 20, 40, 60])
    g = dataclasses.replace(g, edge_i=g.edge_i[~g.edge_loop], edge_j=g.edge_j[~g.edge_loop],
                            edge_T=g.edge_T[~g.edge_loop], edge_s=g.edge_s[~g.edge_loop],
                            edge_info=g.edge_info[~g.edge_loop],
                            edge_loop=g.edge_loop[~g.edge_loop], prior_i=idx,
                            prior_xyz=truth[idx, :3, 3], prior_sigma=np.full(4, 0.05))
    a0 = ate(truth, drifted, "none").rmse
    res = optimise(g)
    a1 = ate(truth, res.poses, "none").rmse
    off = np.abs(res.poses[idx, :3, 3] - truth[idx, :3, 3]).max()
    # measured (deterministic): ATE 1.707 m -> Sim(3) graph 0.213 m with the priors met to
    # 0.019 m; SE(3) graph 1.07 m (it cannot shrink the drifted steps)
    if sim3:
        assert a1 < 0.2 * a0 and off < 0.05, (a0, a1, off)
    else:
        assert 0.4 * a0 < a1 < 0.8 * a0, (a0, a1)
    with pytest.raises(MapError, match="position prior refers"):
        dataclasses.replace(g, prior_i=np.array([0, 20, 40, 99]))


def test_anchored_graph_starts_in_the_map_frame_and_keeps_to_it():
    """``kartvo odometry --map --loop-closure``: the VO's graph lives in its own frame and units,
    the map's positions in metres. mapping.closure.anchored moves the graph onto them (a Sim(3)
    fit) and adds them as priors, so the solve starts next to them; it then holds the drifted
    chain (no loop) to them."""
    import dataclasses

    from mapping.closure import anchored
    from vo.evaluate import apply_similarity

    truth, drifted, g3, _ = _drift_graphs(1.003)
    g = dataclasses.replace(g3, edge_i=g3.edge_i[~g3.edge_loop], edge_j=g3.edge_j[~g3.edge_loop],
                            edge_T=g3.edge_T[~g3.edge_loop], edge_s=g3.edge_s[~g3.edge_loop],
                            edge_info=g3.edge_info[~g3.edge_loop],
                            edge_loop=g3.edge_loop[~g3.edge_loop])
    # the map's frame: rotated 60 deg, 0.25 map units per VO unit, 2 km away
    R = Rotation.from_euler("z", 60, degrees=True).as_matrix()
    t, s = np.array([2000.0, -500.0, 3.0]), 0.25
    map_truth = apply_similarity(truth, R, t, s)
    idx = np.array([0, 20, 40, 60])
    a = anchored(g, idx, map_truth[idx, :3, 3], np.full(4, 0.05))
    start = ate(map_truth, a.poses, "none").rmse
    res = optimise(a)
    end = ate(map_truth, res.poses, "none").rmse
    off = np.abs(res.poses[idx, :3, 3] - map_truth[idx, :3, 3]).max()
    # measured (deterministic): ATE in the map frame, no alignment, 0.179 m at the start (the
    # fit) -> 0.090 m; the priors met to 0.049 m (their sigma 0.05 m)
    assert start < 0.3 and end < 0.6 * start and off < 0.1, (start, end, off)
    with pytest.raises(MapError, match="3 or more"):
        anchored(g, idx[:2], map_truth[idx[:2], :3, 3], np.full(2, 0.05))


@pytest.mark.parametrize("sim3", [False, True])
def test_fast_solve_ends_where_plain_lm_ends(sim3):
    """Gauss-Newton steps with the LM fallback, METIS, and the rejection pass's early first stop
    (the defaults) reach the solution of GTSAM's plain LM run to convergence in both passes
    (COLAMD, no early stop): the same rejected loops, poses within 1 mm on a 20 m ring."""
    from dataclasses import replace

    from mapping.graphsim import drift_graph

    truth = _ring(400, 20.0)
    g = drift_graph(np.concatenate([truth, truth[1:]]), seed=2, wrong_fraction=0.2,
                    min_gap=150).graph
    if sim3:
        g = chain_graph(g.poses, np.stack([g.edge_i, g.edge_j], 1)[g.edge_loop],
                        g.edge_T[g.edge_loop], sim3=True)
    fast = optimise(g, MapConfig())
    plain = optimise(g, replace(MapConfig(), lm_gauss_newton_steps=False, lm_ordering="COLAMD",
                                reject_settle_tol=0.0))
    assert fast.loops.rejected.any()
    np.testing.assert_array_equal(fast.loops.rejected, plain.loops.rejected)
    assert np.abs(fast.poses[:, :3, 3] - plain.poses[:, :3, 3]).max() < 1e-3
    np.testing.assert_allclose(fast.loops.residual_after, plain.loops.residual_after, atol=0.05)

"""g2o files: round trips (ours and GTSAM's writeG2o), `kartvo optimise`, and bad input as
one clear MapError (never a hang)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping import MapError
from mapping.g2o import read_g2o, write_g2o
from mapping.posegraph import chain_graph, optimise, relative
from vo.cli import main as kartvo
from vo.trajectory import Trajectory

KARTVO = Path(sys.executable).with_name("kartvo")


def _square_loop(n_side: int = 10, sim3: bool = False, noise: float = 0.0, seed: int = 0):
    """A planar square drive (4 sides of n_side steps) with one loop back to the start."""
    rng = np.random.default_rng(seed)
    poses = []
    T = np.eye(4)
    for k in range(4 * n_side):
        poses.append(T.copy())
        step = np.eye(4)
        step[0, 3] = 1.0
        if (k + 1) % n_side == 0:
            c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
            step[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        T = T @ step
    truth = np.array(poses)
    drifted = truth.copy()
    for k in range(1, len(drifted)):
        rel, _ = relative(truth[k - 1], truth[k])
        rel[:3, 3] += rng.normal(0, noise, 3)
        drifted[k] = drifted[k - 1] @ rel
    loopT, _ = relative(truth[0], truth[-1])
    g = chain_graph(drifted, np.array([[0, len(truth) - 1]]), loopT[None], sim3=sim3)
    return g, truth


@pytest.mark.parametrize("sim3", [False, True])
def test_round_trip(tmp_path: Path, sim3: bool):
    g, _ = _square_loop(sim3=sim3, noise=0.05)
    f = write_g2o(tmp_path / "g.g2o", g)
    h = read_g2o(f)
    assert h.sim3 == sim3
    np.testing.assert_array_equal(h.ids, g.ids)
    np.testing.assert_allclose(h.poses, g.poses, atol=1e-7)
    np.testing.assert_allclose(h.edge_T, g.edge_T, atol=1e-7)
    np.testing.assert_allclose(h.edge_info, g.edge_info, rtol=1e-7)
    np.testing.assert_array_equal(h.edge_loop, g.edge_loop)
    assert h.n_loops == 1


def test_reads_what_gtsam_writes_and_gtsam_reads_ours(tmp_path: Path):
    import gtsam

    from mapping.posegraph import _values, build_factor_graph

    g, _ = _square_loop(noise=0.05)
    # GTSAM writes it (without the prior: writeG2o only writes between factors)
    graph = build_factor_graph(g, "none", 1.0)
    between = gtsam.NonlinearFactorGraph()
    for k in range(1, graph.size()):
        between.add(graph.at(k))
    gtsam.writeG2o(between, _values(g), str(tmp_path / "gtsam.g2o"))
    h = read_g2o(tmp_path / "gtsam.g2o")
    # GTSAM writes 6 significant digits
    np.testing.assert_allclose(h.poses, g.poses, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(h.edge_T, g.edge_T, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(h.edge_info, g.edge_info, rtol=1e-4)
    # GTSAM reads ours: same measurements and noise
    write_g2o(tmp_path / "ours.g2o", g)
    gg, vv = gtsam.readG2o(str(tmp_path / "ours.g2o"), True)
    assert gg.size() == len(g.edge_i) and vv.size() == len(g.ids)
    f0 = gg.at(0)
    np.testing.assert_allclose(f0.measured().matrix(), g.edge_T[0], atol=1e-7)
    np.testing.assert_allclose(f0.noiseModel().sigmas(), 1 / np.sqrt(np.diag(g.edge_info[0])),
                               rtol=1e-5)


def test_optimise_command_closes_the_square(tmp_path: Path, capsys):
    g, truth = _square_loop(noise=0.05, seed=3)
    write_g2o(tmp_path / "g.g2o", g)
    rc = kartvo(["optimise", str(tmp_path / "g.g2o"), "-o", str(tmp_path / "o.txt"),
                 "--format", "kitti", "--loops-csv", str(tmp_path / "loops.csv"), "-q"])
    out = capsys.readouterr().out
    assert rc == 0 and "1 loops" in out
    est = Trajectory.from_kitti(tmp_path / "o.txt")
    assert len(est) == len(truth)             # one line per vertex, id order
    before = np.linalg.norm(g.poses[-1, :3, 3] - truth[-1, :3, 3])
    after = np.linalg.norm(est.poses[-1, :3, 3] - truth[-1, :3, 3])
    # 40 steps of 5 cm noise: the end drifts 0.84 m (seed 3). The loop (true start-end motion,
    # MapConfig's loop sigma sqrt(5) x odometry) pulls it to 0.12 m; after/before over seeds 0-9:
    # 0.076-0.144 (mean 0.103), as the 5 : 39 ratio of loop to chain variance predicts (~0.11)
    assert before > 0.5 and after < 0.2 * before
    assert (tmp_path / "loops.csv").read_text().count("\n") == 2


def _graph_text(sim3: bool = False) -> list[str]:
    g, _ = _square_loop(n_side=3, sim3=sim3)
    return g


@pytest.mark.parametrize("mutate, message", [
    (lambda L: L + ["VERTEX_SE2 99 0 0 0"], "unsupported type VERTEX_SE2"),
    (lambda L: L + ["FOO 1 2 3"], "unknown line type"),
    (lambda L: [L[0].replace("QUAT 0 0 ", "QUAT 0 nan ", 1)] + L[1:], "not finite"),
    (lambda L: [L[0].replace("QUAT 0 0 ", "QUAT x 0 ", 1)] + L[1:], "not a non-negative"),
    (lambda L: L + [L[-1].replace("EDGE_SE3:QUAT 0 11", "EDGE_SE3:QUAT 0 77")],
     "vertex 77, which the file does not define"),
    (lambda L: [ln for ln in L if not ln.startswith("EDGE_SE3:QUAT 5 6 ")
                and not ln.startswith("EDGE_SE3:QUAT 0 11 ")], "disconnected components"),
    (lambda L: [ln if not ln.startswith("EDGE_SE3:QUAT 0 1 ") else
                " ".join(ln.split()[:10] + ["-1"] + ln.split()[11:]) for ln in L],
     "not positive definite"),
    (lambda L: L + [L[0]], "defined twice"),
    (lambda L: [L[0] + " 5"] + L[1:], "needs 8 values"),
    (lambda L: [], "no vertices"),
    (lambda L: L + ["VERTEX_SIM3:QUAT 50 0 0 0 0 0 0 1 1"], "mixes SE3 and SIM3"),
    (lambda L: [L[0].replace(" 0 0 0 1", " 0 0 0 0")] + L[1:], "quaternion norm"),
])
def test_bad_input_is_one_clear_error(tmp_path: Path, mutate, message):
    _assert_mutation_refused(tmp_path, _graph_text(), mutate, message)


def _assert_mutation_refused(tmp_path: Path, g, mutate, message: str) -> None:
    """``g`` written, its lines changed by ``mutate``: reading them is one MapError matching
    ``message`` and naming the file."""
    write_g2o(tmp_path / "ok.g2o", g)
    lines = (tmp_path / "ok.g2o").read_text().splitlines()
    bad = tmp_path / "bad.g2o"
    bad.write_text("\n".join(mutate(lines)) + "\n")
    with pytest.raises(MapError, match=message) as e:
        read_g2o(bad)
    assert str(bad) in str(e.value)


def test_cli_bad_graph_one_line_no_traceback(tmp_path: Path):
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 nan 0 0 0 0 0 1\n")
    r = subprocess.run([str(KARTVO), "optimise", str(bad), "-o", str(tmp_path / "o.txt")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "kartvo: error:" in r.stderr
    assert "not finite" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([str(KARTVO), "optimise", str(tmp_path / "none.g2o"), "-o",
                        str(tmp_path / "no" / "o.txt")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "does not exist" in r.stderr


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text(alphabet="VERTEXEDGSE3:QUAT0123456789.-+eInaf #\n", max_size=60),
                max_size=8))
def test_fuzzed_files_raise_maperror_or_parse(tmp_path_factory, lines):
    f = tmp_path_factory.mktemp("fz") / "f.g2o"
    f.write_text("\n".join(lines))
    try:
        g = read_g2o(f)
    except MapError:
        return
    assert len(g.ids) >= 1


def test_optimise_single_vertex_graph(tmp_path: Path):
    f = tmp_path / "one.g2o"
    f.write_text("VERTEX_SE3:QUAT 7 1 2 3 0 0 0 1\n")
    res = optimise(read_g2o(f))
    np.testing.assert_allclose(res.poses[0, :3, 3], [1, 2, 3])


def test_non_consecutive_odometry_edges_keep_their_kind(tmp_path: Path):
    """Keyframe graphs join covisible keyframes with odometry (non-robust) edges; the file marks
    them with a comment g2o and GTSAM skip, so they do not come back as loops."""
    import gtsam

    from mapping.posegraph import PoseGraph

    g, _ = _square_loop(n_side=3)
    T, _ = relative(g.poses[2], g.poses[5])
    h = PoseGraph(ids=g.ids, poses=g.poses, scales=g.scales,
                  edge_i=np.r_[g.edge_i, 2], edge_j=np.r_[g.edge_j, 5],
                  edge_T=np.concatenate([g.edge_T, T[None]]), edge_s=np.r_[g.edge_s, 1.0],
                  edge_info=np.concatenate([g.edge_info, g.edge_info[:1]]),
                  edge_loop=np.r_[g.edge_loop, False], sim3=False)
    f = write_g2o(tmp_path / "k.g2o", h)
    assert "# kartvo odometry 2 5" in f.read_text()
    back = read_g2o(f)
    np.testing.assert_array_equal(back.edge_loop, h.edge_loop)
    gg, _ = gtsam.readG2o(str(f), True)
    assert gg.size() == len(h.edge_i)


def _with_priors(g, every: int = 5, sigma: float = 0.3, seed: int = 1):
    """``g`` with position priors on every ``every``-th vertex (noisy true-ish positions)."""
    from dataclasses import replace

    rng = np.random.default_rng(seed)
    idx = np.arange(0, len(g.ids), every, dtype=np.int64)
    xyz = g.poses[idx, :3, 3] + rng.normal(0, 0.1, (len(idx), 3))
    sig = np.full(len(idx), sigma) * (1 + 0.5 * (idx % 2))
    return replace(g, prior_i=idx, prior_xyz=xyz, prior_sigma=sig)


@pytest.mark.parametrize("sim3", [False, True])
def test_position_priors_round_trip_and_optimise_alike(tmp_path: Path, sim3: bool):
    """Map positions given as priors (``kartvo odometry --map --loop-closure``) survive the
    file: g2o's EDGE_SE3_XYZ_PRIOR lines, and the read graph optimises to the same poses."""
    g = _with_priors(_square_loop(sim3=sim3, noise=0.05)[0])
    f = write_g2o(tmp_path / "g.g2o", g)
    text = f.read_text()
    assert text.count("EDGE_SE3_XYZ_PRIOR ") == len(g.prior_i) == 8
    assert text.count("PARAMS_SE3OFFSET 0 ") == 1
    h = read_g2o(f)
    np.testing.assert_array_equal(h.prior_i, g.prior_i)
    np.testing.assert_allclose(h.prior_xyz, g.prior_xyz, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(h.prior_sigma, g.prior_sigma, rtol=1e-8)
    a, b = optimise(g), optimise(h)
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-6)
    # the priors act: without them the optimised positions differ
    from dataclasses import replace

    c = optimise(replace(h, prior_i=h.prior_i[:0], prior_xyz=h.prior_xyz[:0],
                         prior_sigma=h.prior_sigma[:0]))
    assert np.abs(c.poses[:, :3, 3] - a.poses[:, :3, 3]).max() > 0.01


def test_gtsam_reads_our_se3_file_with_priors(tmp_path: Path):
    """The prior lines are g2o's own type (EdgeSE3XYZPrior with an identity offset)."""
    import gtsam

    g = _with_priors(_square_loop(noise=0.05)[0])
    write_g2o(tmp_path / "p.g2o", g)
    gg, vv = gtsam.readG2o(str(tmp_path / "p.g2o"), True)
    assert vv.size() == len(g.ids) and gg.size() >= len(g.edge_i)


@pytest.mark.parametrize("mutate, message", [
    (lambda L: [ln for ln in L if not ln.startswith("PARAMS_SE3OFFSET")],
     "refers to parameter 0, which no earlier PARAMS_SE3OFFSET"),
    (lambda L: [ln.replace("PARAMS_SE3OFFSET 0 0 0 0", "PARAMS_SE3OFFSET 0 0.5 0 0")
                for ln in L], "only the identity PARAMS_SE3OFFSET"),
    (lambda L: [_prior_info(ln, "4 0 0 9 0 9") for ln in L], "must be isotropic"),
    (lambda L: [_prior_info(ln, "4 0.1 0 4 0 4") for ln in L], "must be isotropic"),
    (lambda L: [_prior_info(ln, "0 0 0 0 0 0") for ln in L], "must be isotropic"),
    (lambda L: [_prior_info(ln, "4 0 0 4 0") for ln in L], "needs 11 values"),
    (lambda L: L + ["EDGE_SE3_XYZ_PRIOR 99 0 1 2 3 1 0 0 1 0 1"],
     "prior on vertex 99, which the file does not define"),
    (lambda L: L + ["EDGE_SE3_XYZ_PRIOR 1 0 nan 2 3 1 0 0 1 0 1"], "not finite"),
])
def test_bad_prior_lines_are_one_clear_error(tmp_path: Path, mutate, message):
    _assert_mutation_refused(tmp_path, _with_priors(_square_loop(n_side=3)[0], every=4),
                             mutate, message)


def _prior_info(line: str, info: str) -> str:
    """A prior line with its information values replaced."""
    if not line.startswith("EDGE_SE3_XYZ_PRIOR"):
        return line
    return " ".join(line.split()[:6] + info.split())

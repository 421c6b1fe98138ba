"""`kartvo map build` / `kartvo map query` on a short rendered recording: the build on Dask, its
files, resuming an interrupted build, and the query CSV."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mapping.geomap import build_map
from retrieval.config import RetrievalConfig
from retrieval.mapfile import MANIFEST, load_map
from vo.cli import main as kartvo

SMALL = ["--n-features", "300", "--vocab-size", "16", "--pca", "8"]


@pytest.fixture(scope="module")
def rec() -> Path:
    from vo.demo import ensure_recording

    return ensure_recording(quick=True)         # 40 frames of the demo UTrack, cached


@pytest.fixture(scope="module")
def built(rec: Path, tmp_path_factory) -> Path:
    """A map of the even frames 0-22 (the geotag file lists only those)."""
    tmp = tmp_path_factory.mktemp("geomap")
    lines = (rec / "groundtruth" / "geotags.csv").read_text().splitlines()
    tags = tmp / "even.csv"
    tags.write_text("\n".join(lines[:1] + lines[1::2]) + "\n")
    out = tmp / "map"
    rc = kartvo(["map", "build", str(rec), "--geotags", str(tags), "-o", str(out), "--frames",
                 "0:24", "--workers", "1", "-q", *SMALL])
    assert rc == 0
    return out


def test_build_writes_a_checked_map(built: Path, rec: Path) -> None:
    gm = load_map(built)
    assert list(gm.frame) == list(range(0, 24, 2))      # source indices; untagged rows left out
    m = json.loads((built / MANIFEST).read_text())
    assert m["counts"]["frames"] == 12 and m["build"]["workers"] == 1
    assert m["build"]["frames_without_tag"] == 12
    assert m["vocabulary"]["words"] == 16 and m["pca"]["dim"] == 8
    assert not (built / ".partial").exists()
    # camera centres = geotag body pose @ mount: 20 cm ahead of and 19 cm above the tag
    tags = np.loadtxt(rec / "groundtruth" / "geotags.csv", delimiter=",", skiprows=1)
    gt = np.loadtxt(rec / "groundtruth" / "centre_tum.txt")
    np.testing.assert_allclose(gm.position[:, :2], gt[0:24:2, 1:3], atol=0.02)
    assert np.all(np.linalg.norm(gm.position[:, :2] - tags[0:24:2, 2:4], axis=1) > 0.15)


def test_query_csv(built: Path, rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "q.csv"
    assert kartvo(["map", "query", str(built), str(rec), "--frames", "13:17", "-k", "3",
                   "-o", str(out), "-q"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["query", "rank", "map_frame", "distance", "inliers", "x", "y", "z"]
    assert [int(r["query"]) for r in rows] == [13, 13, 13, 14, 14, 14, 15, 15, 15, 16, 16, 16]
    assert [int(r["rank"]) for r in rows[:3]] == [1, 2, 3]
    gt = np.loadtxt(rec / "groundtruth" / "centre_tum.txt")
    for r in rows[::3]:
        # map = even frames 0-22, 0.8 m apart: an even query finds itself, an odd one (0.4 m
        # from two map frames) one of its neighbours
        q = int(r["query"])
        assert abs(int(r["map_frame"]) - q) == q % 2 and int(r["inliers"]) >= 20
        err = np.linalg.norm([float(r["x"]), float(r["y"])] - gt[q, 1:3])
        # measured: 0.001 m for the even queries (themselves), 0.400 m for the odd ones (on
        # this straight the rays are parallel, so the nearest verified frame's position)
        assert err <= 0.45


def test_interrupted_build_resumes(rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "m"
    cfg = RetrievalConfig(n_features=300, vocab_size=16, pca_dim=8)

    class Stop(Exception):
        pass

    def stop_after(it, total, desc):
        for i, x in enumerate(it):
            if desc == "features" and i == 20:
                raise Stop
            yield x

    with pytest.raises(Stop):
        build_map(rec, rec / "groundtruth" / "geotags.csv", out, cfg, frames=slice(0, 24),
                  workers=1, processes=False, chunk=4, progress=stop_after)
    saved = sorted(p.name for p in (out / ".partial").glob("feat_*.npz"))
    assert saved and not (out / MANIFEST).exists()      # no map until the build completes
    r = build_map(rec, rec / "groundtruth" / "geotags.csv", out, cfg, frames=slice(0, 24),
                  workers=1, processes=False, chunk=4)
    assert r.chunks_resumed == len(saved) and r.frames == 24
    assert len(load_map(out)) == 24


def test_build_on_an_existing_scheduler(rec: Path, tmp_path: Path) -> None:
    from dask.distributed import LocalCluster

    cfg = RetrievalConfig(n_features=300, vocab_size=16, pca_dim=4)
    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cl:
        r = build_map(rec, rec / "groundtruth" / "geotags.csv", tmp_path / "m", cfg,
                      frames=slice(0, 8), scheduler=cl.scheduler_address)
    assert r.workers == 1 and len(load_map(tmp_path / "m")) == 8


def test_unreachable_scheduler_is_one_line(rec: Path, tmp_path: Path, capsys) -> None:
    assert kartvo(["map", "build", str(rec), "-o", str(tmp_path / "m"), "--scheduler",
                   "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error:") and "Dask scheduler" in err
    assert "Traceback" not in err


def test_odometry_map_refused_before_the_run(rec: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "t.txt"
    assert kartvo(["odometry", str(rec), "--map", str(tmp_path / "nope"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error:") and "map folder not found" in err
    assert not out.exists()


def test_odometry_map_and_loop_closure_hold_the_graph_to_the_map(built: Path, rec: Path,
                                                                 tmp_path: Path,
                                                                 capsys) -> None:
    """``--map`` with ``--loop-closure``: the map's verified keyframe positions become position
    priors of the pose graph (its trajectory is in the map's frame without a refit), and
    ``--set map.map_priors=false`` is the graph alone. 40 frames, the map holds the even frames
    0-22, so there is no loop: the priors are what moves the poses.

    What this short run can show is the mechanism, not a gain: position error without
    alignment (map alone / with priors), six draws of the map (even or odd frames x 300 / 400
    / 500 features): even 0.541 / 0.342, 0.720 / 0.893, 1.299 / 1.380; odd 0.435 / 0.480,
    0.433 / 0.480, 0.384 / 0.405 m. On so short and precise a run (VO Sim(3) 0.022 m, fixes
    sigma 0.36 m) the priors hardly move the keyframes (rms distance to the fixes 0.306 ->
    0.305 m, 0.163 -> 0.163, 0.637 -> 0.636 on three draws): the difference is the frame, the
    graph's own Sim(3) fit to the kept fixes (mapping.closure.anchored) against the map
    stage's, and neither is better across draws (notes/STATUS.md). On two laps with drift the
    priors help (seed 3, map of lap 1: 0.055 -> 0.024 m; the demo 0.054 -> 0.023 m)."""
    from vo.sources import open_source
    from vo.trajectory import Trajectory

    gt = open_source(rec, cam="centre").groundtruth.positions
    errs = {}
    graphs = tmp_path / "graphs"
    for name, extra in (("map", []), ("priors", ["--loop-closure", "--save-graph", str(graphs)]),
                        ("graph", ["--loop-closure", "--set", "map.map_priors=false"])):
        out = tmp_path / f"{name}.txt"
        assert kartvo(["odometry", str(rec), "--map", str(built), "-o", str(out), "-q",
                       *extra]) == 0
        text = capsys.readouterr().out
        assert ("pose graph held to" in text) == (name == "priors"), text
        est = Trajectory.load(out).positions
        errs[name] = float(np.sqrt(np.mean(np.sum((est - gt) ** 2, axis=1))))
    print(errs)
    # measured here (the even 300-feature draw): map alone 0.541 m, graph alone 0.541 m (no
    # loop: the VO refitted to the map's frame), with the priors 0.342 m. Over the six draws
    # the priors' error is 0.63-1.24 x the map's: a guard that the graph stays in the map's
    # frame (a graph left in the VO's frame is metres off), not a claim of a gain
    assert errs["graph"] == pytest.approx(errs["map"], rel=1e-6)
    assert errs["priors"] <= 1.5 * errs["map"], errs
    # the saved graph carries the priors: optimising the file again gives the same keyframes
    from mapping.config import MapConfig
    from mapping.g2o import read_g2o
    from mapping.posegraph import optimise

    g = read_g2o(graphs / "graph_initial.g2o")
    assert len(g.prior_i) >= 3
    again = optimise(g, MapConfig()).poses
    saved = read_g2o(graphs / "graph_optimised.g2o").poses
    np.testing.assert_allclose(again[:, :3, 3], saved[:, :3, 3], atol=1e-5)

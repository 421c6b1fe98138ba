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
    out = tmp_path_factory.mktemp("geomap") / "map"
    rc = kartvo(["map", "build", str(rec), "-o", str(out), "--frames", "0:24", "--workers",
                 "1", "-q", *SMALL])
    assert rc == 0
    return out


def test_build_writes_a_checked_map(built: Path, rec: Path) -> None:
    gm = load_map(built)
    assert list(gm.frame) == list(range(24))            # --frames kept the source indices
    m = json.loads((built / MANIFEST).read_text())
    assert m["counts"]["frames"] == 24 and m["build"]["workers"] == 1
    assert m["vocabulary"]["words"] == 16 and m["pca"]["dim"] == 8
    assert not (built / ".partial").exists()
    # camera centres = geotag body pose @ mount: 20 cm ahead of and 19 cm above the tag
    tags = np.loadtxt(rec / "groundtruth" / "geotags.csv", delimiter=",", skiprows=1)
    gt = np.loadtxt(rec / "groundtruth" / "centre_tum.txt")
    np.testing.assert_allclose(gm.position[:, :2], gt[:24, 1:3], atol=0.02)
    assert np.all(np.linalg.norm(gm.position[:, :2] - tags[:24, 2:4], axis=1) > 0.15)


def test_query_csv(built: Path, rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "q.csv"
    assert kartvo(["map", "query", str(built), str(rec), "--frames", "26:30", "-k", "3",
                   "-o", str(out), "-q"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["query", "rank", "map_frame", "distance", "inliers", "x", "y", "z"]
    assert [int(r["query"]) for r in rows] == [26, 26, 26, 27, 27, 27, 28, 28, 28, 29, 29, 29]
    assert [int(r["rank"]) for r in rows[:3]] == [1, 2, 3]
    gt = np.loadtxt(rec / "groundtruth" / "centre_tum.txt")
    for r in rows[::3]:
        # map = frames 0-23, 0.4 m apart: the best map frame is among the last ones, verified
        assert int(r["map_frame"]) >= 20 and int(r["inliers"]) >= 20
        q = gt[int(r["query"]), 1:3]
        err = np.linalg.norm([float(r["x"]), float(r["y"])] - q)
        # the position comes from map frames (the query is 1.2-2.4 m past the map's end):
        # no worse than the nearest map frame plus half a frame spacing
        assert err <= np.linalg.norm(gt[23, 1:3] - q) + 0.2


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

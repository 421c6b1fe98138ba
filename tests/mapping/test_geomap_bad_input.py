"""Bad input to `kartvo map build` / `kartvo map query`: one line "kartvo: error: ...", exit
code 2, no traceback, no output written."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.retrieval.test_mapfile import small_map
from vo.cli import main as kartvo

from .test_geomap import SMALL, rec  # noqa: F401 - module fixture


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A small map (100x80 images) written by the map format itself, no build needed."""
    from retrieval.mapfile import save_map

    d = tmp_path_factory.mktemp("badmap") / "m"
    save_map(d, small_map())
    return d


def _one_line_error(capsys, msg: str) -> None:
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error:"), err
    assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_source_without_geotags(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    import cv2
    import numpy as np

    for i in range(3):
        cv2.imwrite(str(folder / f"{i:06d}.png"), np.zeros((48, 64), np.uint8))
    assert kartvo(["map", "build", str(folder), "-o", str(tmp_path / "m")]) == 2
    _one_line_error(capsys, "the source has no geotags")
    assert not (tmp_path / "m").exists()


def test_geotags_matching_no_frame(rec: Path, tmp_path: Path, capsys) -> None:  # noqa: F811
    tags = tmp_path / "tags.csv"
    tags.write_text("index,x,y,z\n9000,0,0,0\n9001,1,0,0\n")
    assert kartvo(["map", "build", str(rec), "--geotags", str(tags), "-o",
                   str(tmp_path / "m"), "--workers", "1", *SMALL]) == 2
    _one_line_error(capsys, "no frame of the source has a geotag")
    assert not (tmp_path / "m" / "manifest.json").exists()


@pytest.mark.parametrize("text,msg", [
    ("index,u,v\n0,1,2\n", "neither x,y,z nor lat,lon"),
    ("index,x,y,z\nzz,1,1,1\nyy,1,1,1\n0,1,1,1\n", "mostly garbled"),
    ("", "empty"),
])
def test_garbled_geotag_files_refused(rec: Path, tmp_path: Path, capsys, text: str,  # noqa: F811
                                      msg: str) -> None:
    tags = tmp_path / "tags.csv"
    tags.write_text(text)
    assert kartvo(["map", "build", str(rec), "--geotags", str(tags), "-o",
                   str(tmp_path / "m")]) == 2
    _one_line_error(capsys, msg)


def test_some_garbled_rows_skipped_and_named(rec: Path, tmp_path: Path, capsys,  # noqa: F811
                                             caplog) -> None:
    src = (rec / "groundtruth" / "geotags.csv").read_text().splitlines()
    lines = src[:1] + src[1:13]
    lines[3] = "2,0.2,abc,0,0,0,0,0"                  # frame 2 garbled -> skipped
    tags = tmp_path / "tags.csv"
    tags.write_text("\n".join(lines) + "\n")           # frames 12.. absent -> not in the map
    out = tmp_path / "m"
    assert kartvo(["map", "build", str(rec), "--geotags", str(tags), "-o", str(out),
                   "--frames", "0:16", "--workers", "1", *SMALL]) == 0
    text = capsys.readouterr().out
    assert "1 garbled geotag rows skipped" in text and "5 frames without a geotag" in text
    assert any("line 4 skipped" in r.getMessage() for r in caplog.records)
    from retrieval.mapfile import load_map

    assert list(load_map(out).frame) == [0, 1, 3, 4, 5, 6, 7, 8, 9, 10, 11]


def _folder_424x240(folder: Path, n: int) -> Path:
    """``n`` random 424x240 images with their intrinsics (another camera than the map's)."""
    import cv2
    import numpy as np

    from vo.camera import PinholeCamera, save_json

    folder.mkdir()
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:06d}.png"),
                    np.random.default_rng(i).integers(0, 255, (240, 424), np.uint8))
    save_json(PinholeCamera(280.0, 280.0, 211.5, 119.5, 424, 240), folder / "intrinsics.json")
    return folder


def test_query_image_of_another_size(built: Path, tmp_path: Path, capsys) -> None:  # noqa: F811
    folder = _folder_424x240(tmp_path / "small", 2)
    assert kartvo(["map", "query", str(built), str(folder), "-o", str(tmp_path / "q.csv")]) == 2
    _one_line_error(capsys, "424x240")        # the map's images are 100x80
    assert not (tmp_path / "q.csv").exists()


def test_odometry_map_of_another_camera_fails_before_the_vo(built: Path, tmp_path: Path,
                                                             capsys, monkeypatch) -> None:  # noqa: F811
    """`odometry --map` with images of another size: one line before the VO runs, not after."""
    import vo.odometry

    folder = _folder_424x240(tmp_path / "other", 3)

    def no_vo(*a, **k):
        raise AssertionError("the VO ran before the map's image size was checked")

    monkeypatch.setattr(vo.odometry, "run_vo", no_vo)
    out = tmp_path / "t.txt"
    assert kartvo(["odometry", str(folder), "--map", str(built), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error:") and len(err.strip().splitlines()) == 1, err
    assert "424x240" in err and "100x80" in err and "other" in err, err
    assert not out.exists()


@pytest.mark.parametrize("args,msg", [
    (["--workers", "0"], "--workers must be at least 1"),
    (["--vocab-size", "1"], "vocabulary size"),
    (["--frames", "5"], "START:STOP"),
])
def test_bad_options(rec: Path, tmp_path: Path, capsys, args, msg) -> None:  # noqa: F811
    assert kartvo(["map", "build", str(rec), "-o", str(tmp_path / "m"), *args]) == 2
    _one_line_error(capsys, msg)


def test_existing_map_not_overwritten(built: Path, rec: Path, tmp_path: Path,  # noqa: F811
                                      capsys) -> None:
    d = tmp_path / "copy"
    shutil.copytree(built, d)
    assert kartvo(["map", "build", str(rec), "-o", str(d)]) == 2
    _one_line_error(capsys, "already holds a map")

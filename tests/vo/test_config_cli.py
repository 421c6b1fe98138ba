"""The settings options on the commands (`--config`, `--set`, `--preset`) and `kartvo config`."""

from __future__ import annotations

import json
import tomllib

import pytest

from tests.conftest import dataset
from vo.cli import main as kartvo


def test_config_show_prints_every_section_and_reads_back(tmp_path, capsys):
    assert kartvo(["config", "show", "--preset", "road", "--set", "vo.ratio=0.8",
                   "--set", "lane.far_straight=False"]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    assert {"vo", "lane"} <= set(data)
    assert data["vo"]["ratio"] == 0.8 and data["vo"]["features"] == "sift"
    assert data["lane"]["far_straight"] is False          # not bool("False")
    assert data["lane"]["channel"] == "white_yellow"      # from the road preset
    assert "ratio = 0.8    # default 0.7" in text
    # the printed file is a config file: the same settings come back from it
    f = tmp_path / "shown.toml"
    assert kartvo(["config", "show", "--config", str(f.with_name("none.toml"))]) == 2
    f.write_text(text)
    out = tmp_path / "again.toml"
    assert kartvo(["config", "show", "--config", str(f), "-o", str(out), "-q"]) == 0
    again = tomllib.loads(out.read_text())
    assert again == data


def test_config_show_sections_presets_and_errors(capsys):
    assert kartvo(["config", "show", "--section", "vo"]) == 0
    assert set(tomllib.loads(capsys.readouterr().out)) == {"vo"}
    assert kartvo(["config", "presets"]) == 0
    assert "road" in capsys.readouterr().out
    for argv, msg in ((["--set", "vo.refine_window=2.9"], "vo.refine_window=2.9: expected a "
                       "whole number"),
                      (["--set", "lane.canny_low=-5"], "canny_low must be >= 0"),
                      (["--set", "vo.klt_window=-5"], "klt_window must be an odd number"),
                      (["--set", "ratio=0.8"], "name the section"),
                      (["--preset", "nosuch"], "unknown preset 'nosuch'"),
                      (["--section", "nosuch"], "unknown config section [nosuch]")):
        assert kartvo(["config", "show", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("kartvo: error:") and msg in err, err
        assert err.count("\n") == 1 and "Traceback" not in err


def test_lane_detect_takes_set_config_and_preset_files_alike(tmp_path, capsys):
    img = dataset("lanes_udacity_p1") / "test_images" / "solidWhiteRight.jpg"

    def detect(*extra: str) -> dict:
        out = tmp_path / "det.json"
        assert kartvo(["lane", "detect", str(img), "--preset", "road", "-o", str(out), "-q",
                       *extra]) == 0
        return json.loads(out.read_text())["images"][0]

    base = detect()
    assert base["left"] is not None and base["right"] is not None
    # the ROI cut to the bottom 5 % of the rows: what is found lies in it (measured: the left
    # boundary is lost, the right one shrinks to rows 518-533 of 540)
    cut = detect("--set", "roi_top=0.95")
    assert cut != base
    for side in ("left", "right"):
        if cut[side] is not None:
            assert min(cut[side][1], cut[side][3]) >= 0.95 * 540 - 1
    cfg = tmp_path / "lane.toml"
    cfg.write_text("[lane]\nroi_top = 0.95\n")
    assert detect("--config", str(cfg)) == cut
    cfg.write_text("[lane.preprocess]\nroi_top = 0.95\n")        # sub-tables group keys only
    assert detect("--set", "lane.roi_top=0.5", "--config", str(cfg)) == detect(
        "--set", "lane.roi_top=0.5")                             # --set wins over --config
    bad = tmp_path / "bad.toml"
    bad.write_text("[lane]\nfar_straight = \"perhaps\"\n")
    assert kartvo(["lane", "detect", str(img), "-o", str(tmp_path / "x.json"), "--config",
                   str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "far_straight" in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_odometry_takes_set_after_config_and_options_last(tmp_path, capsys):
    cfg = tmp_path / "vo.toml"
    cfg.write_text('[vo]\nfeatures = "sift"\nmatcher = "bf"\n[lane]\ncanny_low = 10\n')
    out = tmp_path / "t.txt"
    rc = kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(out), "--max-frames", "6",
                 "--config", str(cfg), "--set", "vo.matcher=klt", "--features", "orb", "-q"])
    assert rc == 0
    assert "orb+klt" in capsys.readouterr().out
    # a bad value in any section of the file stops the run before any work
    cfg.write_text('[vo]\nfeatures = "orb"\n[lane]\ncanny_low = -5\n')
    assert kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(out.with_name("u.txt")),
                   "--config", str(cfg)]) == 2
    assert "canny_low must be >= 0" in capsys.readouterr().err
    assert not out.with_name("u.txt").exists()


@pytest.mark.parametrize("item,msg", [("vo.fuse_points=maybe", "expected true or false"),
                                      ("vo.n_features=2.9", "expected a whole number"),
                                      ("vo.no_such=1", "unknown setting")])
def test_odometry_bad_set_is_one_line(tmp_path, capsys, item, msg):
    rc = kartvo(["odometry", str(dataset("kitti06_vo")), "-o", str(tmp_path / "x.txt"),
                 "--set", item])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error: --set " + item.split("=")[0]) and msg in err

from __future__ import annotations

import json

import pytest

from lanefollow import LaneError
from lanefollow.cli import main
from tests.conftest import dataset


def test_detect_eval_on_labels_file(tmp_path, capsys):
    labels = dataset("lanes_udacity_p1") / "labels.json"
    out = tmp_path / "det.json"
    assert main(["detect", str(labels), "--preset", "road", "-o", str(out), "-q",
                 "--annotate", str(tmp_path / "ann")]) == 0
    d = json.loads(out.read_text())
    assert d["format"] == "kartvo-lane-labels/1" and len(d["images"]) == 16
    e = d["images"][0]
    assert {"file", "width", "height", "left", "right"} <= set(e)
    assert e["left"][1] >= e["left"][3]  # bottom point first
    assert len(list((tmp_path / "ann").glob("*.png"))) == 16
    assert main(["eval", str(labels), str(out), "--threshold", "5",
                 "--json", str(tmp_path / "e.json")]) == 0
    text = capsys.readouterr().out
    assert "precision 1.0000  recall 1.0000  F1 1.0000" in text


def test_detect_single_image_and_video(tmp_path):
    img = dataset("lanes_udacity_p1") / "test_images" / "solidWhiteRight.jpg"
    out = tmp_path / "one.json"
    assert main(["detect", str(img), "--preset", "road", "-o", str(out), "-q"]) == 0
    assert json.loads(out.read_text())["images"][0]["left"] is not None
    vid = dataset("lanes_udacity_p1") / "test_videos" / "solidWhiteRight.mp4"
    out = tmp_path / "vid.json"
    ann = tmp_path / "ann.avi"
    assert main(["detect", str(vid), "--preset", "road", "-o", str(out), "-q", "--max-frames",
                 "12", "--annotate", str(ann)]) == 0
    imgs = json.loads(out.read_text())["images"]
    assert len(imgs) == 12 and imgs[3]["file"] == "solidWhiteRight.mp4#000003"
    # a dash-cam clip never seen while tuning: the solid right line is found in every frame
    assert all(i["right"] is not None for i in imgs)
    assert ann.is_file() and ann.stat().st_size > 1000


def test_steer_on_recording(quick_recording, tmp_path, capsys):
    png, csv = tmp_path / "steer.png", tmp_path / "steer.csv"
    assert main(["steer", str(quick_recording), "--plot", str(png), "--csv", str(csv),
                 "-q"]) == 0
    text = capsys.readouterr().out
    assert "vs ideal steer: MAE" in text and png.is_file()
    head = csv.read_text().splitlines()[0].split(",")
    assert {"derived", "manual", "ideal", "boundaries"} <= set(head)


def test_errors_are_lane_errors(tmp_path):
    with pytest.raises(LaneError):
        main(["detect", str(tmp_path / "missing.png"), "-o", str(tmp_path / "x.json")])
    with pytest.raises(LaneError):
        main(["bogus"])
    assert main([]) == 2

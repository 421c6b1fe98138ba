"""`kartvo lane detect|steer` on plain inputs (issue 9, section 6): a plain folder of images with a
nominal camera and a warning, --calib and --source-type, overlay videos at the source's frame
rate, overlay names of negatives that are not hidden files, and the hint when the logged manual
steer has the other sign convention."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from lanefollow.cli import main, sign_hint
from lanefollow.files import annotation_name
from tests.badinput import builders as b
from tests.conftest import dataset
from vo.errors import KartvoError


def _udacity_folder(tmp_path: Path) -> Path:
    """The six Udacity P1 test images as a plain folder (no calibration beside them)."""
    src = dataset("lanes_udacity_p1") / "test_images"
    d = tmp_path / "road"
    shutil.copytree(src, d)
    return d


def test_detect_plain_folder_nominal_camera_with_warning(tmp_path, caplog):
    d = _udacity_folder(tmp_path)
    out = tmp_path / "det.json"
    with caplog.at_level(logging.WARNING):
        assert main(["detect", str(d), "--preset", "road", "-o", str(out), "-q"]) == 0
    assert any("nominal" in r.getMessage() and "--calib" in r.getMessage()
               for r in caplog.records)
    det = json.loads(out.read_text())
    names = sorted(e["file"] for e in det["images"])
    assert names == sorted(p.name for p in d.iterdir())
    # the same images one by one (no previous frame to help) give the same lines: the folder
    # reader hands the detector the images as they are
    for e in det["images"]:
        one = tmp_path / f"one_{e['file']}.json"
        assert main(["detect", str(d / e["file"]), "--preset", "road", "-o", str(one),
                     "-q"]) == 0
        single = json.loads(one.read_text())["images"][0]
        assert (single["left"] is None) == (e["left"] is None)
        assert (single["right"] is None) == (e["right"] is None)
    # and they score like the labelled originals (labels name test_images/<file>, matched by
    # file name): the road preset finds both lines of all six (F1 1.0 in the lane work)
    labels = dataset("lanes_udacity_p1") / "labels.json"
    js = tmp_path / "eval.json"
    assert main(["eval", str(labels), str(out), "--json", str(js), "-q"]) == 0
    summary = json.loads(js.read_text())["summary"]
    assert summary["FP"] == 0 and summary["FN"] == 0 and summary["TP"] == 6


def test_detect_folder_with_calib_and_source_type(tmp_path, caplog):
    files = b.image_folder(n=3)
    for rel, content in files.items():
        b.write(tmp_path, rel, content)
    (tmp_path / "cam.json").write_text(b.intrinsics())
    out = tmp_path / "det.json"
    with caplog.at_level(logging.WARNING):
        assert main(["detect", str(tmp_path / "imgs"), "--calib", str(tmp_path / "cam.json"),
                     "--source-type", "images", "-o", str(out), "-q"]) == 0
    assert not any("nominal" in r.getMessage() for r in caplog.records)
    assert len(json.loads(out.read_text())["images"]) == 3
    with pytest.raises(KartvoError, match="(?i)kitti"):
        main(["detect", str(tmp_path / "imgs"), "--source-type", "kitti", "-o", str(out)])
    with pytest.raises(KartvoError, match="cam.json"):
        (tmp_path / "cam.json").write_text('{"fx": 1}')
        main(["detect", str(tmp_path / "imgs"), "--calib", str(tmp_path / "cam.json"), "-o",
              str(out)])


def test_steer_plain_folder(tmp_path, capsys):
    d = _udacity_folder(tmp_path)
    csv = tmp_path / "steer.csv"
    assert main(["steer", str(d), "--preset", "road", "--csv", str(csv), "-q"]) == 0
    assert capsys.readouterr().out.startswith("6 frames")
    rows = csv.read_text().splitlines()
    assert len(rows) == 7 and "manual" not in rows[0]


def _video(path: Path, fps: float, n: int = 6) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (b.W, b.H))
    assert w.isOpened()
    for i in range(n):
        w.write(b.texture(i))
    w.release()


@pytest.mark.parametrize("fps", [7.0, 25.0])
def test_annotated_video_keeps_the_source_frame_rate(tmp_path, fps):
    src = tmp_path / "in.avi"
    _video(src, fps)
    out = tmp_path / "overlay.avi"
    assert main(["detect", str(src), "-o", str(tmp_path / "d.json"), "--annotate", str(out),
                 "-q"]) == 0
    cap = cv2.VideoCapture(str(out))
    try:
        assert cap.isOpened()
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(fps, abs=0.01)
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    finally:
        cap.release()


def test_annotated_recording_video_uses_the_recording_fps(tmp_path):
    for rel, content in b.recording(n=5).items():  # recording.json says fps 10, times 0.1 s
        b.write(tmp_path, rel, content)
    meta = json.loads((tmp_path / "rec" / "recording.json").read_text())
    meta["fps"] = 15
    (tmp_path / "rec" / "recording.json").write_text(json.dumps(meta))
    out = tmp_path / "overlay.avi"
    assert main(["detect", str(tmp_path / "rec"), "-o", str(tmp_path / "d.json"), "--annotate",
                 str(out), "-q"]) == 0
    cap = cv2.VideoCapture(str(out))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(15.0, abs=0.01)
    cap.release()


def test_overlay_frame_rate_of_sources(tmp_path):
    """Recordings and tubs have a frame rate; a plain folder of images has none (its reader
    numbers the frames 0, 1, 2 ... as seconds), so its overlay video gets the default."""
    from lanefollow.files import DEFAULT_VIDEO_FPS, iter_items, source_fps

    for rel, content in {**b.image_folder(n=3), **b.tub(n=3)}.items():
        b.write(tmp_path, rel, content)
    _, _, folder = iter_items(tmp_path / "imgs")
    assert source_fps(tmp_path / "imgs", folder) is None
    _, _, tub = iter_items(tmp_path / "tub")   # _timestamp_ms 50 ms apart
    assert source_fps(tmp_path / "tub", tub) == pytest.approx(20.0)
    out = tmp_path / "overlay.avi"
    assert main(["detect", str(tmp_path / "imgs"), "-o", str(tmp_path / "d.json"), "--annotate",
                 str(out), "-q"]) == 0
    cap = cv2.VideoCapture(str(out))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(DEFAULT_VIDEO_FPS, abs=0.01)
    cap.release()


def test_annotated_negatives_are_not_hidden_files(tmp_path):
    for rel, content in b.labelled_images().items():
        b.write(tmp_path, rel, content)
    b.write(tmp_path, "other/images/000000.png", b.png(7))
    labels = json.loads((tmp_path / "lab" / "labels.json").read_text())
    labels["negatives"] = [{"file": "../other/images/000000.png", "left": None, "right": None}]
    (tmp_path / "lab" / "labels.json").write_text(json.dumps(labels))
    ann = tmp_path / "ann"
    assert main(["detect", str(tmp_path / "lab" / "labels.json"), "-o",
                 str(tmp_path / "d.json"), "--annotate", str(ann), "-q"]) == 0
    names = sorted(p.name for p in ann.iterdir())
    assert len(names) == 3
    assert not [n for n in names if n.startswith(".")], names
    assert "other_images_000000.png" in names
    assert annotation_name("../tum_fr1_rpy_vo/images/000017.png") == \
        "tum_fr1_rpy_vo_images_000017.png"
    assert annotation_name("clip.mp4#000003") == "clip.mp4_000003.png"


def test_sign_hint_only_for_a_negative_correlation():
    assert sign_hint(0.63, 1.0) == ""
    assert sign_hint(float("nan"), 1.0) == ""
    assert sign_hint(-0.1, 1.0) == ""  # near zero says nothing about the convention
    h = sign_hint(-0.63, 1.0)
    assert "flipped" in h and "--manual-sign -1" in h
    assert "--manual-sign 1" in sign_hint(-0.5, -1.0)


@pytest.mark.slow
def test_steer_on_the_tub_says_the_sign_looks_flipped(tmp_path, capsys, caplog):
    """The donkeycar tub logs positive = left (notes/CONTRACTS.md). Over its first 40 frames the
    derived steer correlates with the logged one at r = -0.738 as logged and +0.738 with
    --manual-sign -1 (all 1078 frames: -0.632 / +0.632; the same figure on 3 runs);
    the hint fires below -0.2."""
    tub = dataset("donkeycar_tub_outdoor_sigsfig")
    with caplog.at_level(logging.WARNING):
        assert main(["steer", str(tub), "--preset", "tape", "--max-frames", "40", "-q"]) == 0
    hints = [r.getMessage() for r in caplog.records if "flipped" in r.getMessage()]
    assert len(hints) == 1 and "--manual-sign -1" in hints[0]
    out = capsys.readouterr().out
    corr = float(out.split("correlation ")[1].split()[0])
    assert corr < -0.4
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert main(["steer", str(tub), "--preset", "tape", "--max-frames", "40",
                     "--manual-sign", "-1", "-q"]) == 0
    assert not [r for r in caplog.records if "flipped" in r.getMessage()]
    assert float(capsys.readouterr().out.split("correlation ")[1].split()[0]) > 0.4


def test_plain_folder_images_are_uint8_bgr(tmp_path):
    """A 16-bit grey image in a plain folder reaches the detector as 8-bit BGR."""
    from lanefollow.files import iter_items

    b.write(tmp_path, "imgs/000000.png", b.png16())
    items, n, _ = iter_items(tmp_path / "imgs")
    it = next(items)
    assert n == 1 and it.image.dtype == np.uint8 and it.image.shape == (b.H, b.W, 3)

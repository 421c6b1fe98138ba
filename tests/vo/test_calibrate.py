"""Chessboard calibration on the real Udacity CarND images (vo.calibrate, kartvo calibrate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dataset
from vo.calibrate import calibrate, parse_board
from vo.camera import load_camera
from vo.commands.calibrate import main as calibrate_main
from vo.errors import VOError


@pytest.fixture(scope="module")
def carnd_result(tmp_path_factory):
    images = dataset("chessboard_udacity_carnd") / "images"
    out = tmp_path_factory.mktemp("cal") / "camera.yaml"
    rc = calibrate_main([str(images), "--board", "9x6", "--square", "0.025", "-o", str(out),
                         "-q"])
    assert rc == 0
    return images, out


def test_calibrate_carnd(carnd_result, capsys):
    images, out = carnd_result
    cam = load_camera(out)
    # measured here: 17 of 20 boards, RMS 1.003 px, fx 1156.5, fy 1151.3, cx 671.3, cy 389.2,
    # k1 -0.247 (strong barrel distortion). calibration15.jpg alone has 2.4 px (a poor view).
    assert cam.size == (1280, 720)
    assert cam.fx == pytest.approx(1156.5, abs=5) and cam.fy == pytest.approx(1151.3, abs=5)
    assert cam.cx == pytest.approx(671.3, abs=5) and cam.cy == pytest.approx(389.2, abs=5)
    assert -0.30 < cam.dist[0] < -0.20
    text = out.read_text()
    rms = float(text.split("rms_reprojection_px:")[1].split()[0])
    assert 0.95 < rms < 1.06
    assert "views_used: 17" in text


def test_calibrate_detection_report():
    images = dataset("chessboard_udacity_carnd") / "images"
    files = sorted(images.glob("calibration*.jpg"))
    pick = [f for f in files if f.name in ("calibration1.jpg", "calibration2.jpg",
                                           "calibration3.jpg", "calibration7.jpg",
                                           "calibration18.jpg", "calibration20.jpg")]
    res = calibrate(pick, (9, 6), 0.025)
    assert {f.name for f in res.skipped} == {"calibration1.jpg"}
    # calibration7.jpg is 1281x721: used with the 1280x720 ones
    assert "calibration7.jpg" in {f.name for f in res.used}
    assert res.camera.size == (1280, 720) and res.rms < 1.5
    assert set(res.per_image_rms) == set(res.used)


def test_full_set_detects_17(carnd_result):
    images, out = carnd_result
    # the full run of the CLI fixture used exactly 17 boards; 1, 4 and 5 fail
    assert "views_used: 17" in out.read_text()


def test_yaml_round_trip_same_K(carnd_result):
    _, out = carnd_result
    import cv2

    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    fs.release()
    assert np.array_equal(load_camera(out).K, K)


def test_bad_inputs(tmp_path: Path):
    with pytest.raises(VOError, match="9x6"):
        parse_board("nine")
    with pytest.raises(VOError, match="no such"):
        calibrate([tmp_path / "missing"])
    import cv2

    cv2.imwrite(str(tmp_path / "blank.png"), np.full((60, 80), 128, np.uint8))
    with pytest.raises(VOError, match="no 9x6 chessboard found"):
        calibrate([tmp_path])

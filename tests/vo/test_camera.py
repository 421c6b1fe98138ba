"""Calibration file loaders and writers (vo.camera)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import dataset
from vo.camera import (
    PinholeCamera,
    load_camera,
    nominal_camera,
    save_json,
    save_opencv_yaml,
)
from vo.errors import VOError

ROS_INFO = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [500.5, 0, 320.25, 0, 501.5, 240.75, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1, -0.2, 0.001, 0.002, 0.05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [500, 0, 320, 0, 0, 500, 240, 0, 0, 0, 1, 0]
"""

EUROC_SENSOR = """\
%YAML:1.0
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""


def test_json_shared_data():
    cam = load_camera(dataset("tum_fr1_rpy_vo") / "intrinsics.json")
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (517.306408, 516.469215, 318.64304, 255.313989)
    assert cam.size == (640, 480)
    assert cam.dist == (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)
    assert cam.is_distorted


def test_kitti_unlabelled_calib_needs_size():
    calib = dataset("kitti06_vo") / "calib.txt"
    with pytest.raises(VOError, match="image size unknown") as e:
        load_camera(calib)
    assert e.value.path == calib
    cam = load_camera(calib, size=(1226, 370))
    ref = load_camera(dataset("kitti06_vo") / "intrinsics.json")
    assert np.allclose(cam.K, ref.K) and cam.size == ref.size and not cam.is_distorted


def test_kitti_labelled_calib(tmp_path: Path):
    f = tmp_path / "calib.txt"
    p0 = "7.18856e+02 0 6.071928e+02 0 0 7.18856e+02 1.852157e+02 0 0 0 1 0"
    p2 = "7.0e+02 0 6.0e+02 4.5e+01 0 7.0e+02 1.8e+02 -0.3 0 0 1 0.004"
    f.write_text(f"P0: {p0}\nP1: {p0}\nP2: {p2}\nP3: {p2}\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    cam = load_camera(f, size=(1241, 376))
    assert cam.fx == pytest.approx(718.856) and cam.cy == pytest.approx(185.2157)
    from vo.camera import camera_from_kitti_text

    cam2 = camera_from_kitti_text(f.read_text(), f, (1241, 376), "P2")
    assert cam2.fx == pytest.approx(700.0)


def test_opencv_yaml_roundtrip(tmp_path: Path):
    cam = PinholeCamera(812.5, 811.25, 640.125, 360.5, 1280, 720, (-0.24, 0.1, 1e-3, -2e-4, 0.01))
    out = save_opencv_yaml(cam, tmp_path / "sub" / "camera.yaml")
    text = out.read_text()
    assert "!!opencv-matrix" in text and "image_width: 1280" in text
    back = load_camera(out)
    assert back == cam
    import cv2

    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)  # plain OpenCV reads it too
    assert np.allclose(fs.getNode("camera_matrix").mat(), cam.K)
    fs.release()


def test_opencv_xml_and_old_yaml(tmp_path: Path):
    import cv2

    cam = PinholeCamera(700.0, 701.0, 320.5, 240.25, 640, 480, (0.1, -0.05, 0.0, 0.001, 0.02))
    for name in ("c.xml", "c.yml"):
        fs = cv2.FileStorage(str(tmp_path / name), cv2.FILE_STORAGE_WRITE)
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.dist_array.reshape(-1, 1))
        fs.release()
        assert load_camera(tmp_path / name, size=(640, 480)) == cam
        with pytest.raises(VOError, match="image size unknown"):
            load_camera(tmp_path / name)
    (tmp_path / "bad.xml").write_text("<opencv_storage><camera_matrix><data>1 2</data>")
    with pytest.raises(VOError, match="not valid XML"):
        load_camera(tmp_path / "bad.xml")


def test_hanging_filestorage_input_is_rejected_quickly(tmp_path: Path):
    # cv2.FileStorage (OpenCV 5.1) never returns on this text; our reader must not hang
    f = tmp_path / "x.yaml"
    f.write_text("   rows: 100000000\n*a\n  - b\n   dt: d")
    with pytest.raises(VOError):
        load_camera(f)


def test_json_roundtrip_and_nominal(tmp_path: Path):
    cam = nominal_camera(160, 120, 90.0)
    assert cam.fx == pytest.approx(80.0) and cam.cx == pytest.approx(79.5)
    back = load_camera(save_json(cam, tmp_path / "intrinsics.json"))
    assert back == cam


def test_ros_camera_info(tmp_path: Path):
    f = tmp_path / "camera_info.yaml"
    f.write_text(ROS_INFO)
    cam = load_camera(f)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.5, 501.5, 320.25, 240.75)
    assert cam.size == (640, 480) and cam.dist == (0.1, -0.2, 0.001, 0.002, 0.05)


def test_euroc_sensor_yaml(tmp_path: Path):
    f = tmp_path / "sensor.yaml"
    f.write_text(EUROC_SENSOR)
    cam = load_camera(f)
    assert (cam.fx, cam.cy, cam.size) == (458.654, 248.375, (752, 480))
    assert len(cam.dist) == 4


@pytest.mark.parametrize("name,text,match", [
    ("intrinsics.json", "{not json", "not valid JSON"),
    ("intrinsics.json", '{"fx": 1, "fy": 1, "cx": 0}', "missing key"),
    ("intrinsics.json", '{"fx": -5, "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4}',
     "focal length"),
    ("intrinsics.json", '{"fx": 5, "fy": 5, "cx": 0, "cy": 0, "width": 4, "height": 4, '
     '"distortion": [0.1, 0.2, 0.3]}', "coefficients"),
    ("intrinsics.json", '{"fx": "a", "fy": 5, "cx": 0, "cy": 0, "width": 4, "height": 4}',
     "must be a number"),
    ("calib.txt", "1 2 3\n", "expected 12 numbers"),
    ("calib.txt", "P0: 1 0 2 0 0 1 2 0 0 0 x 0\n", "must be a number"),
    ("calib.txt", "\n# nothing\n", "no P0 line"),
    ("camera.yaml", "image_width: 640\ncamera_matrix:\n  data: [1, 2\n", "unclosed"),
    ("camera.yaml", "image_width: 640\nimage_height: 480\ncamera_matrix:\n  data: [1, 2, 3]\n",
     "9 numbers"),
    ("camera.yaml", "foo: 1\n", "no camera_matrix"),
    ("camera.yaml", ROS_INFO.replace("plumb_bob", "equidistant"), "not supported"),
    ("camera.yaml", "%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n", "camera_matrix"),
])
def test_malformed_calibration_names_file(tmp_path: Path, name: str, text: str, match: str):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(VOError, match=match) as e:
        load_camera(f, size=(640, 480) if name == "calib.txt" else None)
    assert e.value.path == f
    assert str(f) in str(e.value)


def test_missing_and_binary_calibration(tmp_path: Path):
    with pytest.raises(VOError, match="not found"):
        load_camera(tmp_path / "nope.json")
    b = tmp_path / "cam.json"
    b.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(VOError, match="UTF-8"):
        load_camera(b)
    with pytest.raises(VOError, match="folder"):
        load_camera(tmp_path)


def test_json_accepts_K_matrix(tmp_path: Path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"K": [[100, 0, 50], [0, 110, 40], [0, 0, 1]], "width": 100,
                             "height": 80}))
    cam = load_camera(f)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (100, 110, 50, 40)

"""Fuzzing the text parsers: any input gives a result or a VOError, never another exception."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vo.camera import PinholeCamera, load_camera, parse_yaml
from vo.errors import VOError
from vo.trajectory import Trajectory, quat_to_rot

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
TMP = Path(tempfile.mkdtemp(prefix="kartvo-fuzz-"))

numberish = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["nan", "inf", "-", "1e400", "0x10", "P0:", "#", ",", "", "e", "1,5"]),
)
line = st.lists(numberish, min_size=0, max_size=14).map(" ".join)
numeric_text = st.lists(line, max_size=6).map("\n".join)
any_text = st.one_of(numeric_text, st.text(max_size=300))


def _write(name: str, text: str) -> Path:
    p = TMP / name
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    return p


@FUZZ
@given(any_text)
def test_trajectory_parsers(text: str):
    try:
        p = _write("traj.txt", text)
    except UnicodeEncodeError:
        return
    for fn in (Trajectory.load, Trajectory.from_tum, Trajectory.from_kitti):
        try:
            t = fn(p)
        except VOError:
            continue
        assert isinstance(t, Trajectory) and len(t) > 0
        assert np.all(np.isfinite(t.poses))


@FUZZ
@given(any_text, st.sampled_from(["c.json", "calib.txt", "c.yaml", "c.xml", "camera"]))
def test_calibration_parsers(text: str, name: str):
    try:
        p = _write(name, text)
    except UnicodeEncodeError:
        return
    try:
        cam = load_camera(p, size=(640, 480))
    except VOError as e:
        assert e.path == p
        return
    assert isinstance(cam, PinholeCamera)


yaml_atoms = st.sampled_from(["a:", "b: 1", "- x", "  - 2", "[1, 2", "]", "{a: [1, {b: 2}]}",
                              "camera_matrix:", "  data: [1, 0, 2, 0, 1, 2, 0, 0, 1]",
                              "image_width: 640", "image_height: 480", "  rows: 3", "'q: x",
                              '"unterminated', "!!tag", "%YAML:1.0", "---", "# c", "\t",
                              "intrinsics: [1, 2, 3, 4]", "resolution: [640, 480]", ":",
                              "camera_matrix: !!opencv-matrix", "   rows: 100000000", "*a",
                              "   dt: d", "   data: [ 1., 0., 2., 0., 1., 2., 0., 0., 1. ]",
                              "distortion_coefficients: !!opencv-matrix", "&x", "? k"])


@FUZZ
@given(st.lists(st.one_of(yaml_atoms, st.text(max_size=20)), max_size=12).map("\n".join))
def test_calibration_yaml(text: str):
    try:
        parse_yaml(text)
    except VOError:
        pass
    try:
        p = _write("ros.yaml", text)
    except UnicodeEncodeError:
        return
    try:
        load_camera(p)
    except VOError:
        pass


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@FUZZ
@given(st.lists(st.tuples(st.floats(0, 2e9), finite, finite, finite,
                          st.lists(st.floats(-1, 1), min_size=4, max_size=4)),
                min_size=1, max_size=20))
def test_round_trip_exact_to_printing_precision(rows):
    q = np.array([r[4] for r in rows])
    if np.any(np.linalg.norm(q, axis=1) < 1e-3):
        return
    P = np.tile(np.eye(4), (len(rows), 1, 1))
    P[:, :3, :3] = quat_to_rot(q)
    P[:, :3, 3] = [r[1:4] for r in rows]
    t = Trajectory([r[0] for r in rows], P)
    t.to_tum(TMP / "a_tum.txt")
    back = Trajectory.from_tum(TMP / "a_tum.txt")
    # %.6f timestamps, %.9g numbers: equal to that precision
    assert np.allclose(back.timestamps, t.timestamps, rtol=0, atol=1e-6)
    assert np.allclose(back.positions, t.positions, rtol=1e-8, atol=1e-300)
    assert np.allclose(back.rotations, t.rotations, atol=1e-8)
    back.to_tum(TMP / "b_tum.txt")
    again = Trajectory.from_tum(TMP / "b_tum.txt")
    assert np.array_equal(again.positions, back.positions)  # stable once printed
    assert np.array_equal(again.timestamps, back.timestamps)
    t.to_kitti(TMP / "a_kitti.txt")
    kb = Trajectory.from_kitti(TMP / "a_kitti.txt")
    assert np.allclose(kb.poses, t.poses, rtol=1e-9, atol=1e-9)
    kb.to_kitti(TMP / "b_kitti.txt")
    assert (TMP / "b_kitti.txt").read_text() == (TMP / "a_kitti.txt").read_text()


# ---- whole sources: random side files around real (tiny) images ------------------------------

side_text = st.one_of(numeric_text, st.text(max_size=120),
                      st.sampled_from(["0\n0.1\n0.2\n", "index,timestamp\n0,1\n1,2\n2,3\n",
                                       '{"fx": 10, "fy": 10, "cx": 4, "cy": 3, "width": 8, '
                                       '"height": 6}', "1 0 0 0 0 1 0 0 0 0 1 0\n" * 3]))


@settings(max_examples=60, deadline=None)
@given(st.fixed_dictionaries({}, optional={
    "times.txt": side_text, "poses.txt": side_text, "frames.csv": side_text,
    "groundtruth.txt": side_text, "intrinsics.json": side_text, "calib.txt": side_text}),
    st.sampled_from([None, "folder", "images", "tum"]))
def test_folder_source_with_random_side_files(files: dict, source_type):
    import shutil

    import cv2

    from vo.sources import open_source

    root = TMP / "seq"
    shutil.rmtree(root, ignore_errors=True)
    (root / "images").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), np.full((6, 8), 40 * i, np.uint8))
    (root / "images" / "000003.png").write_bytes(b"\x89PNG broken")
    for name, text in files.items():
        try:
            (root / name).write_text(text, encoding="utf-8")
        except UnicodeEncodeError:
            return
    if source_type == "tum":
        try:
            (root / "rgb.txt").write_text(files.get("frames.csv", ""), encoding="utf-8")
        except UnicodeEncodeError:
            return
    try:
        src = open_source(root, source_type=source_type, camera=None)
        frames = list(src)
    except VOError:
        return
    assert len(frames) == len(src)
    gt = src.groundtruth
    assert gt is None or len(gt) <= len(frames)

"""Frame sources: layouts, selection options and bad input (vo.sources.*)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import dataset
from vo.camera import PinholeCamera, save_json, save_opencv_yaml
from vo.errors import VOError
from vo.sources import Frame, FrameSource, detect_source_type, open_source
from vo.trajectory import Trajectory, rot_to_quat

CAM = PinholeCamera(50.0, 50.0, 31.5, 23.5, 64, 48)


def _img(i: int, colour: bool = False) -> np.ndarray:
    rng = np.random.default_rng(i)
    a = rng.integers(0, 255, (48, 64, 3) if colour else (48, 64), dtype=np.uint8)
    return a


def _poses(n: int) -> np.ndarray:
    P = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 0.05 * i
        P[i, :3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        P[i, :3, 3] = [0.1 * i, 0.0, 1.0 * i]
    return P


def make_folder(root: Path, n: int = 6, poses: int | None = None, times: bool = True) -> Path:
    (root / "images").mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), _img(i))
    save_json(CAM, root / "intrinsics.json")
    if times:
        (root / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    Trajectory(np.arange(poses or n), _poses(poses or n)).to_kitti(root / "poses.txt")
    return root


# ---- folder layout --------------------------------------------------------------------------

def test_folder_kitti06_real():
    d = dataset("kitti06_vo")
    assert detect_source_type(d) == "folder"
    src = open_source(d)
    assert isinstance(src, FrameSource) and src.path == d
    assert len(src) == 51 and src.camera.size == (1226, 370)
    gt = src.groundtruth
    assert len(gt) == 51 and gt.path_length() == pytest.approx(59.9, abs=0.2)
    frames = list(open_source(d, max_frames=3))
    assert [f.index for f in frames] == [0, 1, 2]
    assert frames[1].timestamp == pytest.approx(0.1044989)
    assert frames[0].image.shape == (370, 1226) and frames[0].image.dtype == np.uint8  # grey
    assert np.allclose(frames[2].gt_pose, gt.poses[2])


def test_folder_tum_with_frames_csv_interpolates_gt(tmp_path: Path):
    d = dataset("tum_fr1_rpy_vo")
    # the same data as a folder source: hide rgb.txt so the folder reader handles it
    work = tmp_path / "tumfolder"
    work.mkdir()
    (work / "images").symlink_to(d / "images")
    for f in ("frames.csv", "groundtruth.txt", "intrinsics.json"):
        shutil.copy(d / f, work / f)
    assert detect_source_type(work) == "folder"
    src = open_source(work, max_frames=20)
    gt = src.groundtruth
    assert len(gt) == 20
    raw = Trajectory.from_tum(d / "groundtruth.txt")
    # each frame's GT lies between the raw samples around its timestamp
    for t, p in zip(gt.timestamps[:5], gt.positions[:5], strict=True):
        j = np.searchsorted(raw.timestamps, t)
        lo, hi = raw.positions[j - 1], raw.positions[j]
        assert np.all(p >= np.minimum(lo, hi) - 1e-9) and np.all(p <= np.maximum(lo, hi) + 1e-9)
        # rotation close to the nearest sample despite the quaternion sign flips in the file
        k = j if abs(raw.timestamps[j] - t) < abs(raw.timestamps[j - 1] - t) else j - 1
        dR = raw.rotations[k].T @ gt.rotations[list(gt.timestamps).index(t)]
        assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 1.5
    # the official-TUM reader on the original folder gives the same GT
    tum = open_source(d, max_frames=20)
    assert detect_source_type(d) == "tum"
    assert np.allclose(tum.groundtruth.poses, gt.poses)
    assert tum.camera == src.camera


def test_selection_options(tmp_path: Path):
    d = make_folder(tmp_path / "seq", n=10)
    src = open_source(d, stride=3)
    assert [f.index for f in src] == [0, 3, 6, 9] and len(src) == 4
    src = open_source(d, indices=[0, 1, 4, 5, 9], max_frames=4)
    assert list(src.frame_indices) == [0, 1, 4, 5]
    assert np.allclose(src.groundtruth.poses, _poses(10)[[0, 1, 4, 5]])
    assert np.allclose(src.groundtruth.timestamps, [0.0, 0.1, 0.4, 0.5])
    with pytest.raises(VOError, match="out of range"):
        open_source(d, indices=[0, 10])
    with pytest.raises(VOError, match="stride"):
        open_source(d, stride=0)
    with pytest.raises(VOError, match="unknown option"):
        open_source(d, bogus=1)
    f = next(iter(open_source(d, grey=False)))
    assert f.image.shape == (48, 64, 3)


def test_camera_override(tmp_path: Path):
    d = make_folder(tmp_path / "seq", n=3)
    other = PinholeCamera(40.0, 41.0, 30.0, 20.0, 64, 48)
    assert open_source(d, camera=other).camera == other
    yaml = save_opencv_yaml(other, tmp_path / "cam.yaml")
    assert open_source(d, camera=yaml).camera == other
    assert next(iter(open_source(d, camera=str(yaml)))).camera == other


def test_corrupt_png_mid_sequence_is_skipped(tmp_path: Path, caplog):
    d = make_folder(tmp_path / "seq", n=6)
    bad = d / "images" / "000003.png"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 3])  # truncated
    src = open_source(d)
    assert len(src) == 6
    with caplog.at_level(logging.WARNING):
        frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 4, 5]
    assert src.skipped == 1 and src.skipped_files == [bad]
    assert "000003.png" in caplog.text
    # once found, the source describes what it yields
    assert len(src) == 5 and len(src.groundtruth) == 5
    assert np.allclose(src.groundtruth.timestamps, [f.timestamp for f in frames])


def test_missing_image_files(tmp_path: Path, caplog):
    d = make_folder(tmp_path / "seq", n=6)
    (d / "images" / "000003.png").unlink()  # a gap: frames keep their numbers and GT
    with caplog.at_level(logging.WARNING):
        src = open_source(d)
    assert "missing" in caplog.text
    assert list(src.frame_indices) == [0, 1, 2, 4, 5]
    assert np.allclose(src.groundtruth.poses, _poses(6)[[0, 1, 2, 4, 5]])
    (d / "images" / "000005.png").unlink()  # now the files end before the poses/times do
    with pytest.raises(VOError, match="6 timestamps") as e:
        open_source(d)
    assert e.value.path == d / "times.txt"
    (d / "times.txt").unlink()
    with pytest.raises(VOError, match="6 poses") as e:
        open_source(d)
    assert e.value.path == d / "poses.txt"


def test_mismatched_poses_and_times(tmp_path: Path):
    d = make_folder(tmp_path / "a", n=6, poses=5)
    with pytest.raises(VOError, match="5 poses") as e:
        open_source(d)
    assert e.value.path.name == "poses.txt"
    d = make_folder(tmp_path / "b", n=6, poses=8)
    with pytest.raises(VOError, match="8 poses"):
        open_source(d)
    d = make_folder(tmp_path / "c", n=6)
    (d / "times.txt").write_text("0\n0.1\n")
    with pytest.raises(VOError, match="2 timestamps") as e:
        open_source(d)
    assert e.value.path.name == "times.txt"


def test_empty_and_missing_folders(tmp_path: Path):
    d = tmp_path / "empty"
    (d / "images").mkdir(parents=True)
    save_json(CAM, d / "intrinsics.json")
    with pytest.raises(VOError, match="no images") as e:
        open_source(d)
    assert e.value.path == d / "images"
    e2 = tmp_path / "nothing"
    e2.mkdir()
    with pytest.raises(VOError, match="cannot tell"):
        open_source(e2)
    with pytest.raises(VOError, match="no such file"):
        open_source(tmp_path / "absent")
    with pytest.raises(VOError, match="unknown source type"):
        open_source(d, source_type="nonsense")


def test_malformed_calibration_in_folder(tmp_path: Path):
    d = make_folder(tmp_path / "seq", n=3)
    (d / "intrinsics.json").write_text('{"fx": 5, "fy": 5}')
    with pytest.raises(VOError, match="missing key") as e:
        open_source(d)
    assert e.value.path == d / "intrinsics.json"


def test_folder_unreadable_every_image(tmp_path: Path):
    d = make_folder(tmp_path / "seq", n=3, times=False)
    for f in (d / "images").iterdir():
        f.write_bytes(b"not a png")
    src = open_source(d)  # the size comes from intrinsics.json: found out when reading
    with pytest.raises(VOError, match="none of the 3 images could be read"):
        list(src)
    (d / "intrinsics.json").unlink()
    Path(d / "calib.txt").write_text("P0: 50 0 31.5 0 0 50 23.5 0 0 0 1 0\n")
    with pytest.raises(VOError, match="none of the first images"):
        open_source(d)


# ---- official layouts -------------------------------------------------------------------------

def test_kitti_official_layout(tmp_path: Path):
    src_dir = dataset("kitti00_vo_5frames")
    seq = tmp_path / "kitti" / "sequences" / "00"
    (seq / "image_0").mkdir(parents=True)
    for f in sorted((src_dir / "images").iterdir()):
        (seq / "image_0" / f.name).symlink_to(f)
    lines = (src_dir / "calib.txt").read_text().split("\n")
    (seq / "calib.txt").write_text(f"P0: {lines[0]}\nP1: {lines[1]}\nP2: {lines[0]}\n"
                                   f"P3: {lines[1]}\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    shutil.copy(src_dir / "times.txt", seq / "times.txt")
    (tmp_path / "kitti" / "poses").mkdir()
    shutil.copy(src_dir / "poses.txt", tmp_path / "kitti" / "poses" / "00.txt")
    root = tmp_path / "kitti"
    assert detect_source_type(root) == "kitti" and detect_source_type(seq) == "kitti"
    for s in (open_source(root, sequence=0), open_source(root), open_source(seq)):
        assert len(s) == 5 and s.camera.fx == pytest.approx(718.856)
        assert s.camera.size == (1241, 376) and len(s.groundtruth) == 5
    with pytest.raises(VOError, match="no sequence 07"):
        open_source(root, sequence="07")


def _write_tum(root: Path, n: int = 8) -> Path:
    (root / "rgb").mkdir(parents=True)
    t0 = 1305031102.175304
    lines = ["# color images", "# timestamp filename"]
    for i in range(n):
        t = t0 + i / 30.0
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), _img(i, colour=True))
        lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    gt_t = t0 - 0.02 + np.arange(0, n / 30.0 + 0.05, 0.01)
    P = np.tile(np.eye(4), (len(gt_t), 1, 1))
    P[:, :3, 3] = np.column_stack((gt_t - t0, np.zeros_like(gt_t), np.zeros_like(gt_t)))
    q = rot_to_quat(P[:, :3, :3])
    q[1::2] *= -1  # sign flips like the real files
    rows = [f"{t:.4f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} " + " ".join(f"{v:.6f}" for v in qq)
            for t, p, qq in zip(gt_t, P[:, :3, 3], q, strict=True)]
    (root / "groundtruth.txt").write_text("# ground truth\n" + "\n".join(rows) + "\n")
    return root


def test_tum_official_layout_default_intrinsics(tmp_path: Path, caplog):
    d = _write_tum(tmp_path / "rgbd_dataset_freiburg2_xyz")
    assert detect_source_type(d) == "tum"
    with caplog.at_level(logging.WARNING):
        src = open_source(d)
    assert "fr2" in caplog.text
    assert src.camera.size == (64, 48)  # scaled from the 640x480 default
    assert src.camera.fx == pytest.approx(52.0908620)
    gt = src.groundtruth
    assert len(gt) == 8
    assert np.allclose(gt.positions[:, 0], gt.timestamps - gt.timestamps[0], atol=2e-4)
    assert np.allclose(gt.rotations, np.eye(3), atol=1e-9)
    f = next(iter(src))
    assert f.image.shape == (48, 64, 3)
    d2 = _write_tum(tmp_path / "my_recording")
    with pytest.raises(VOError, match="freiburg"):
        open_source(d2)
    save_json(CAM, d2 / "intrinsics.json")
    assert open_source(d2).camera == CAM


def test_euroc_layout(tmp_path: Path):
    from tests.vo.test_camera import EUROC_SENSOR

    cam0 = tmp_path / "MH_01" / "mav0" / "cam0"
    (cam0 / "data").mkdir(parents=True)
    t_ns = 1403636579763555584 + np.arange(5, dtype=np.int64) * 50_000_000
    rows = ["#timestamp [ns],filename"]
    for i, t in enumerate(t_ns):
        cv2.imwrite(str(cam0 / "data" / f"{t}.png"), _img(i))
        rows.append(f"{t},{t}.png")
    (cam0 / "data.csv").write_text("\n".join(rows) + "\n")
    (cam0 / "sensor.yaml").write_text(EUROC_SENSOR)
    gtd = tmp_path / "MH_01" / "mav0" / "state_groundtruth_estimate0"
    gtd.mkdir()
    g = [f"{int(t_ns[0]) - 10_000_000 + k * 5_000_000},{k * 0.01},0,0,1,0,0,0"
         for k in range(60)]
    (gtd / "data.csv").write_text("#t,px,py,pz,qw,qx,qy,qz\n" + "\n".join(g) + "\n")
    root = tmp_path / "MH_01"
    assert detect_source_type(root) == "euroc"
    src = open_source(root)
    assert len(src) == 5 and src.camera.fx == 458.654 and src.camera.size == (752, 480)
    gt = src.groundtruth
    assert len(gt) == 5
    # body moves 0.01 m per 5 ms along x; camera pose = T_WB T_BC
    assert gt.positions[1, 0] - gt.positions[0, 0] == pytest.approx(0.1, abs=1e-9)
    assert np.allclose(gt.timestamps, t_ns * 1e-9)


def test_images_folder(tmp_path: Path):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in (1, 2, 10):
        cv2.imwrite(str(d / f"img{i}.jpg"), _img(i, colour=True))
    with pytest.raises(VOError, match="no calibration"):
        open_source(d)
    src = open_source(d, camera="nominal:90", fps=5)
    assert src.camera.fx == pytest.approx(32.0)
    frames = list(src)
    assert [f.timestamp for f in frames] == [0.0, 0.2, 0.4]
    assert src.files[2].name == "img10.jpg"  # natural order
    assert src.groundtruth is None
    save_opencv_yaml(CAM, d / "camera.yaml")
    assert open_source(d).camera == CAM


def test_video_source():
    v = dataset("lanes_udacity_p1") / "test_videos" / "solidWhiteRight.mp4"
    assert detect_source_type(v) == "video"
    with pytest.raises(VOError, match="no calibration"):
        open_source(v)
    src = open_source(v, camera="nominal:60", stride=40, max_frames=4)
    frames = list(src)
    assert [f.index for f in frames] == [0, 40, 80, 120]
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 1.6, 3.2, 4.8])
    assert frames[0].image.shape == (540, 960, 3) and len(src) == 4
    assert isinstance(src, FrameSource) and src.groundtruth is None and src.skipped == 0
    irregular = open_source(v, camera="nominal:60", indices=[7, 2, 3])
    assert [f.index for f in irregular] == [7, 2, 3]


def test_donkeycar_real_tub(caplog):
    d = dataset("donkeycar_tub_outdoor_sigsfig")
    assert detect_source_type(d) == "donkeycar"
    with caplog.at_level(logging.WARNING):
        src = open_source(d, stride=50)
    assert "nominal" in caplog.text
    assert src.camera.size == (160, 120) and src.camera.fx == pytest.approx(71.6, abs=0.1)
    c = src.controls
    assert set(c) >= {"timestamp", "steer", "throttle", "brake"}
    assert all(len(v) == len(src) for v in c.values()) and len(src) == 22
    assert c["record_index"][0] == 12000 and c["throttle"][0] == 0.25
    assert np.all(np.abs(c["steer"]) <= 1) and np.all(c["brake"] == 0)
    frames = list(src)
    assert isinstance(frames[0], Frame) and frames[0].image.shape == (120, 160, 3)
    assert frames[1].timestamp == pytest.approx(c["timestamp"][1])


def test_donkeycar_deleted_and_bad_lines(tmp_path: Path):
    d = tmp_path / "tub"
    (d / "images").mkdir(parents=True)
    recs = []
    for i in range(5):
        cv2.imwrite(str(d / "images" / f"{i}_cam_image_array_.jpg"), _img(i, colour=True))
        recs.append(json.dumps({"_index": i, "_timestamp_ms": 1000 + 50 * i,
                                "cam/image_array": f"{i}_cam_image_array_.jpg",
                                "user/angle": 0.1 * i, "user/throttle": 0.3, "user/mode": "user"}))
    (d / "catalog_0.catalog").write_text("\n".join(recs[:3]) + "\n{broken\n")
    (d / "catalog_1.catalog").write_text("\n".join(recs[3:]) + "\n")
    (d / "manifest.json").write_text(
        '["cam/image_array", "user/angle"]\n["image_array", "float"]\n{}\n{}\n'
        + json.dumps({"paths": ["catalog_0.catalog", "catalog_1.catalog"],
                      "deleted_indexes": [1]}) + "\n")
    src = open_source(d)
    assert list(src.controls["record_index"]) == [0, 2, 3, 4]
    assert src.controls["steer"] == pytest.approx([0.0, 0.2, 0.3, 0.4])
    assert src.bad_catalog_lines == 1
    (d / "catalog_1.catalog").unlink()
    with pytest.raises(VOError, match="missing") as e:
        open_source(d)
    assert e.value.path.name == "catalog_1.catalog"

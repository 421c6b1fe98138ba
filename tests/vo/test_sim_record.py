"""Recording writer (layout of notes/CONTRACTS.md), resume, and the `kartvo sim` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vo.cli import main as kartvo
from vo.errors import VOError
from vo.sim.record import geo_of, render_recording
from vo.trajectory import Trajectory

SMALL = dict(width=212, height=120, nuisances="none", max_frames=6)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "rec"
    return render_recording(track="utrack", laps=2, seed=3, out=out, progress=False, **SMALL)


def test_layout(rec):
    meta = json.loads((rec / "recording.json").read_text())
    assert meta["format"] == "kartvo-recording/1" and meta["synthetic"] is True
    assert meta["cameras"] == ["centre", "left", "right"]
    assert {"lat", "lon"} <= set(meta["geo_origin"]) and meta["fps"] == 10.0
    assert (rec / "COMPLETE").exists()
    head = (rec / "controls.csv").read_text().splitlines()
    assert head[0] == "index,timestamp,steer,throttle,brake" and len(head) == 7
    for cam in meta["cameras"]:
        intr = json.loads((rec / cam / "intrinsics.json").read_text())
        assert {"fx", "fy", "cx", "cy", "width", "height", "distortion", "mount"} <= set(intr)
        assert len(list((rec / cam / "images").glob("*.png"))) == 6
        tum = Trajectory.from_tum(rec / "groundtruth" / f"{cam}_tum.txt")
        kit = Trajectory.from_kitti(rec / "groundtruth" / f"{cam}_kitti.txt")
        assert len(tum) == 6 and np.allclose(tum.poses, kit.poses, atol=1e-6)
        lanes = json.loads((rec / "groundtruth" / f"lanes_{cam}.json").read_text())
        assert lanes["format"] == "kartvo-lane-labels/1" and len(lanes["images"]) == 6
        e = lanes["images"][0]
        assert e["file"] == f"{cam}/images/000000.png" and e["width"] == intr["width"]
    gt = rec / "groundtruth"
    assert (gt / "geotags.csv").read_text().startswith("index,timestamp,x,y,z,lat,lon,yaw_deg")
    assert (gt / "lateral.csv").read_text().startswith(
        "index,timestamp,lateral_offset_cm,heading_error_deg,lane_width_cm,curvature_1pm")
    assert (gt / "revisits.csv").read_text().startswith("index,earlier_index,distance_m")


def test_camera_pose_matches_mount(rec):
    """Centre-camera pose = body pose (geotags) composed with the mount."""
    intr = json.loads((rec / "centre" / "intrinsics.json").read_text())
    T_bc = np.array(intr["mount"]["T_body_cam"])
    tum = Trajectory.from_tum(rec / "groundtruth" / "centre_tum.txt")
    rows = (rec / "groundtruth" / "geotags.csv").read_text().splitlines()[1:]
    x, y, yaw = (float(v) for v in np.array(rows[0].split(","))[[2, 3, 7]])
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    pos = np.array([x, y, 0]) + np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ T_bc[:3, 3]
    assert np.allclose(tum.poses[0][:3, 3], pos, atol=0.01)  # vibration moves it by mm


def test_resume_and_settings_guard(rec, tmp_path):
    out = tmp_path / "r"
    render_recording(track="utrack", laps=1, seed=3, out=out, progress=False, **SMALL)
    first = (out / "centre" / "images" / "000003.png").read_bytes()
    # simulate a crash: no COMPLETE, frames 3.. missing
    (out / "COMPLETE").unlink()
    for cam in ("centre", "left", "right"):
        for i in range(3, 6):
            (out / cam / "images" / f"{i:06d}.png").unlink()
    render_recording(track="utrack", laps=1, seed=3, out=out, progress=False, **SMALL)
    assert (out / "COMPLETE").exists()
    assert (out / "centre" / "images" / "000003.png").read_bytes() == first
    with pytest.raises(VOError, match="other settings"):
        render_recording(track="utrack", laps=1, seed=4, out=out, progress=False, **SMALL)
    render_recording(track="utrack", laps=1, seed=4, out=out, progress=False, overwrite=True,
                     **SMALL)
    assert json.loads((out / "recording.json").read_text())["seed"] == 4


def test_quick_render_for_demo(tmp_path):
    out = render_recording(out=tmp_path / "q", quick=True, progress=False, cameras=("centre",),
                           width=212, height=120, nuisances="none")
    assert len(list((out / "centre" / "images").glob("*.png"))) == 40


def test_geo_conversion():
    ll = geo_of(np.array([[0.0, 0.0], [0.0, 111.32], [68.3, 0.0]]), (52.2393, 6.8490))
    assert np.allclose(ll[0], (52.2393, 6.8490))
    assert ll[1, 0] - 52.2393 == pytest.approx(0.001, rel=0.01)
    assert ll[2, 1] - 6.8490 == pytest.approx(0.001, rel=0.01)


@pytest.mark.parametrize("args,msg", [
    (["--track", "moon"], "unknown track"),
    (["--laps", "-1"], "lap count"),
    (["--width", "0"], "size"),
    (["--cameras", "roof"], "unknown camera"),
    (["--fps", "0"], "fps"),
])
def test_cli_bad_input_one_line(args, msg, tmp_path, capsys):
    rc = kartvo(["sim", "render", "-q", "-o", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("kartvo: error:") and msg in err and "\n" not in err


def test_cli_bad_rig_one_line(tmp_path, capsys):
    for rig, msg in (({"centre": {"pitch_deg": 60}}, "horizon"), ({"centre": {"fx": 0}}, "focal"),
                     ({"centre": {"zoom": 2}}, "unknown key")):
        f = tmp_path / "rig.json"
        f.write_text(json.dumps(rig))
        rc = kartvo(["sim", "render", "-q", "--rig", str(f), "-o", str(tmp_path / "x")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and msg in err and "\n" not in err


def test_custom_rig(tmp_path):
    out = render_recording(out=tmp_path / "r", progress=False, nuisances="none", max_frames=2,
                           rig={"centre": {"width": 200, "height": 100, "z": 0.3}})
    intr = json.loads((out / "centre" / "intrinsics.json").read_text())
    assert intr["width"] == 200 and intr["mount"]["z"] == 0.3
    assert json.loads((out / "recording.json").read_text())["cameras"] == ["centre"]


def test_cli_render(tmp_path, capsys):
    rc = kartvo(["sim", "render", "-q", "--track", "circuit", "--frames", "2", "--cameras",
                 "centre", "--width", "212", "--height", "120", "--nuisances", "harsh",
                 "-o", str(tmp_path / "c")])
    assert rc == 0 and (tmp_path / "c" / "COMPLETE").exists()
    assert kartvo(["sim", "tracks"]) == 0
    assert "utrack" in capsys.readouterr().out

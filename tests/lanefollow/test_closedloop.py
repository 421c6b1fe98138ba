"""Closed loop: the production controller drives the simulated kart with rendered cameras.

The full-lap checks at 848x480 cost ~100 s of CPU per lap on this machine (three rendered
cameras and the lane pipeline at 30 ticks/s), beyond the CI budget: they run with
KARTVO_STRESS=1. The default run keeps the start-offset comparison over the first 12 % of a
lap (straight and bend entry), the kart model, determinism and the command line.
"""

from __future__ import annotations

import json
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from lanefollow.closedloop import SimOptions, run_closed_loop
from lanefollow.sim import KartModel, KartParams, KartState
from vo.cli import main as kartvo

STRESS = pytest.mark.skipif(os.environ.get("KARTVO_STRESS") != "1",
                            reason="full 848x480 closed-loop laps: set KARTVO_STRESS=1")


# ---- the kart model ---------------------------------------------------------------------------

def _drive(p: KartParams, throttle: float, seconds: float, steer: float = 0.0) -> KartModel:
    k = KartModel(p, KartState(0.0, 0.0, 0.0))
    k.throttle, k.brake, k.steer_rad = throttle, 0.0, steer
    for _ in range(int(seconds * 1000)):
        k.step(0.001)
    return k


def test_kart_model_speed_misalignment_and_brake() -> None:
    p = KartParams()
    k = _drive(p, 0.35, 8.0)
    scrub = 9.81 * p.cornering_per_rad * math.radians(p.misalign_deg) ** 2 * p.speed_tau_s
    assert k.s.v == pytest.approx(0.35 * p.speed_per_throttle - scrub, rel=1e-3)
    assert k.s.y > 0.05 and k.s.yaw > 0          # the misaligned wheels pull it left
    straight = _drive(KartParams(misalign_deg=0.0), 0.35, 8.0)
    assert abs(straight.s.y) < 1e-9 and straight.s.x > 14
    # a right steer of the wheel-angle limit turns it right on the bicycle radius
    turn = _drive(KartParams(misalign_deg=0.0), 0.2, 6.0, steer=math.radians(25.0))
    assert turn.s.yaw < 0
    v = turn.s.v
    turn.throttle, turn.brake = 0.0, 1.0
    for _ in range(2000):
        turn.step(0.001)
    assert turn.s.v == 0.0 and v / p.brake_decel < 2.0


def test_servo_rate_and_wheel_limit() -> None:
    k = KartModel(KartParams(misalign_deg=0.0), KartState(0, 0, 0))
    k.steer_rad, k.rate_rad_s = 1.0, math.radians(100.0)   # beyond the 25 deg limit
    k.step(0.1)
    assert -k.s.delta == pytest.approx(math.radians(10.0))
    for _ in range(10):
        k.step(0.1)
    assert -k.s.delta == pytest.approx(math.radians(25.0))


# ---- closed loop with rendered cameras ----------------------------------------------------------

def test_closed_loop_is_deterministic() -> None:
    o = SimOptions(laps=1e6, max_time_s=0.7, width=212, height=120, start_offset_m=0.1)
    a, b = run_closed_loop(o), run_closed_loop(o)
    for k in ("steer", "offset_m", "x", "y", "throttle"):
        assert np.array_equal(a.series[k], b.series[k]), k
    assert a.report["decision_sources"] == b.report["decision_sources"]


@pytest.mark.slow
def test_vanishing_point_steer_keeps_the_start_offset() -> None:
    """From 30 cm right of the lane centre the intercept steer brings the kart back; the
    vanishing-point steer sees only the heading error and keeps most of the offset (seed study
    Part 2, here in closed loop). First 12 % of a counter-clockwise lap (7.4 s), 848x480,
    seed 1 (deterministic). Measured: intercept MAE 7.87 cm with the default steer trim (8.15
    without), vanishing 18.57 cm (18.4 without): ratio 2.36. The margin over 2 is thin on this
    short window; over the full lap (KARTVO_STRESS test) the ratio is 12x."""
    base = dict(laps=0.12, start_offset_m=0.30, direction="ccw")
    inter = run_closed_loop(SimOptions(steer_method="intercept", **base)).report
    van = run_closed_loop(SimOptions(steer_method="vanishing", **base)).report
    assert inter["off_track_events"] == 0 and van["off_track_events"] == 0
    assert van["mae_deviation_cm"] >= 2.0 * inter["mae_deviation_cm"], (inter, van)


@pytest.mark.slow
@STRESS
@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_full_lap_intercept_steer(direction: str) -> None:
    """UTrack, 848x480, default nuisances, intercept steer, one full lap from the lane centre:
    MAE <= 1.5 cm (the real kart: 2.37-3.22 cm), no tyre on a boundary line.
    Measured (nuisance seeds 1 / 2): ccw 0.952 / 0.912 cm (max 3.15 / 2.32 cm), cw 0.981 /
    1.005 cm (max 2.42 / 2.49 cm); lap 49.4 s. Without the steer trim (trim_ki = 0): ccw
    0.844 cm, cw 2.555 cm (3.2 cm outside in the right bends: the misalignment's bias)."""
    r = run_closed_loop(SimOptions(direction=direction, laps=1.0)).report
    assert r["laps_completed"] == 1 and r["final_state"] == "engaged"
    assert r["off_track_events"] == 0
    assert r["mae_deviation_cm"] <= 1.5, r


@pytest.mark.slow
@STRESS
def test_full_lap_start_offset() -> None:
    """From 30 cm right, one counter-clockwise lap. Measured: intercept 1.97 cm (1.81 without
    the trim), vanishing 24.12 cm (24.01 without): the kart crosses the lane in the first bend
    and rides along the left line held in by the off-track module (the seed's observation)."""
    base = dict(laps=1.0, start_offset_m=0.30, direction="ccw")
    inter = run_closed_loop(SimOptions(steer_method="intercept", **base)).report
    van = run_closed_loop(SimOptions(steer_method="vanishing", **base)).report
    assert inter["off_track_events"] == 0
    assert van["mae_deviation_cm"] >= 2.0 * inter["mae_deviation_cm"], (inter, van)


# ---- command line -------------------------------------------------------------------------------

def test_drive_sim_cli_report_plot_and_recording(tmp_path: Path) -> None:
    from vo.sources import open_source

    rep, png, rec = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "rec"
    rc = kartvo(["drive", "--sim", "--laps", "0.01", "--width", "212", "--height", "120",
                 "--nuisances", "none", "--report", str(rep), "--plot", str(png),
                 "--record", str(rec), "-q"])
    assert rc == 0
    r = json.loads(rep.read_text())
    for k in ("mae_deviation_cm", "max_deviation_cm", "off_track_events", "laps_completed",
              "lap_time_s", "dropped_ticks", "latency_ms_p50", "latency_ms_p99",
              "steer_method"):
        assert k in r
    assert r["steer_method"] == "intercept" and png.stat().st_size > 10_000
    src = open_source(rec, cam="left")
    # every tick is recorded; a camera's image only on the ticks its grabber had a frame for
    # (on a loaded machine the side cameras' first frames can come a few ticks after the first
    # tick: a CI run had 35 left images in 39 ticks)
    assert r["recording"]["ticks"] == r["ticks"]
    assert r["ticks"] // 2 <= len(src) <= r["ticks"]
    assert src.controls["throttle"][-1] > 0


@pytest.mark.parametrize("argv,msg", [
    (["drive"], "give --sim"),
    (["drive", "--sim", "--fault", "melt@3"], "bad fault spec"),
    (["drive", "--sim", "--laps", "0"], "--laps must be a positive number"),
    (["drive", "--sim", "--fps", "0"], "--fps must be a positive number"),
    (["drive", "--sim", "--duration", "-1"], "--duration must be a positive number"),
    (["drive", "--sim", "--report", "/no/such/dir/r.json"], "does not exist"),
    (["drive", "--can", "bogus"], "bad CAN bus spec"),
    (["drive", "--sim", "--set", "drive.halt_brake=3"], "halt_brake"),
    (["drive", "--sim", "--set", "lane.canny_low=-5"], "canny_low"),
    (["can", "listen"], "unknown can command"),
    (["can", "monitor", "--can", "nosuch:x"], "cannot open CAN bus"),
])
def test_bad_input_is_one_line(argv: list[str], msg: str, capsys) -> None:
    assert kartvo(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kartvo: error:") and msg in err[0], err


def test_can_monitor_decodes_and_counts(capsys) -> None:
    import can

    from lanefollow.can import KartCodec, open_bus

    stop = threading.Event()
    chan = "test-monitor-cli"

    def talk() -> None:
        bus = open_bus(f"virtual:{chan}")
        c = KartCodec()
        try:
            while not stop.is_set():
                for fid, data in [c.heartbeat("ECU_HEARTBEAT", "MODE", 1), (0x7FF, b"\x00")]:
                    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                stop.wait(0.01)
        finally:
            bus.shutdown()

    th = threading.Thread(target=talk)
    th.start()
    try:
        assert kartvo(["can", "monitor", "--can", f"virtual:{chan}", "--count", "6"]) == 0
    finally:
        stop.set()
        th.join()
    out = capsys.readouterr().out
    assert "ECU_HEARTBEAT" in out and "MODE=auto" in out and "0x7FF ignored" in out
    assert "unknown 3" in out or "unknown 2" in out or "unknown 4" in out


@pytest.mark.slow
def test_demo_stage_quick(tmp_path: Path) -> None:
    from lanefollow.demo_drive import stage
    from vo.demo import DemoContext

    sec = stage(DemoContext(recording=tmp_path / "unused", out=tmp_path / "demo", quick=True))
    assert sec.ok, sec.markdown
    assert sec.figures[0].is_file() and (tmp_path / "demo" / "drive_report.json").is_file()
    assert sec.metrics["off-track events"] == 0


def test_drive_kart_mode_with_video_cameras_and_virtual_bus(tmp_path: Path, capsys) -> None:
    """The kart path (threads, OpenCV captures, a real bus spec) with videos standing in for
    the cameras and no ECU on the bus: it never engages (no heartbeat) and stops cleanly."""
    import cv2

    from vo.sources import open_source

    vid = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 30, (848, 480))
    for i in range(60):
        w.write(np.full((480, 848, 3), 40 + i, np.uint8))
    w.release()
    rec = tmp_path / "rec"
    rc = kartvo(["drive", "--can", "virtual:test-kart-mode", "--cameras",
                 f"{vid},{vid},{vid}", "--duration", "1.0", "--engage", "--record", str(rec),
                 "-q"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["ticks"] >= 5 and out["transitions"] == []
    src = open_source(rec, cam="centre")
    assert len(src) > 0 and np.all(src.controls["throttle"] == 0)

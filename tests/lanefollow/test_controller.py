"""The controller on the simulated kart with a scripted perception (no rendering): engagement,
faults ending in throttle 0 + brake on the bus within 100 ms, limits, latest-frame slots."""

from __future__ import annotations

import gc
import threading

import numpy as np
import pytest

from lanefollow import LaneError
from lanefollow.can import KartCodec, open_bus
from lanefollow.closedloop import SimOptions, parse_fault, run_closed_loop
from lanefollow.config import LaneConfig
from lanefollow.controller import DISENGAGED, ENGAGED, HALTED, Controller, ThreadedLoop
from lanefollow.drive_config import DriveConfig
from lanefollow.fusion import Fusion
from lanefollow.parts import BoundedQueue, CollectorPacer, Grabber, LatestSlot
from lanefollow.simreport import halt_on_bus
from lanefollow.steer import SteerCommand


class _Decision:
    def __init__(self, cmd: SteerCommand) -> None:
        self.command = cmd


def cruise(_c, _l, _r) -> _Decision:
    return _Decision(SteerCommand(0.0, 0.35, "centre", "scripted"))


def _opts(*faults: str, max_time: float = 2.0, **kw) -> SimOptions:
    return SimOptions(render=False, width=212, height=120, nuisances="none",
                      max_time_s=max_time, faults=tuple(parse_fault(f) for f in faults), **kw)


@pytest.fixture(scope="module")
def rig():
    return None  # scripted perception: no rendered world needed


def test_starts_disengaged_and_drives_only_after_engage(rig) -> None:
    r = run_closed_loop(_opts(max_time=1.0, engage_at_s=0.5), rig=rig, perception=cruise)
    t, v = r.series["t"], r.series["speed"]
    assert np.all(v[t <= 0.5] == 0.0)                     # parked until engaged
    assert v[-1] > 0.3
    before = [s for tt, n, s in r.bus_log if n == "ACCEL_CMD" and tt < 0.5]
    assert before and all(s["ENABLE"] == 0 for s in before)
    after = [s for tt, n, s in r.bus_log if n == "ACCEL_CMD" and tt > 0.6]
    assert after and all(s["ENABLE"] == 1 and s["ACCEL_CMD"] == pytest.approx(0.35)
                         for s in after)
    tr = r.report["transitions"]
    assert tr[0]["from"] == DISENGAGED and tr[0]["to"] == ENGAGED and "engage" in tr[0]["cause"]


@pytest.mark.parametrize("spec,cause", [
    ("stall:centre@1.0", "camera centre stalled"),
    ("stall:left@1.0", "camera left stalled"),
    ("heartbeat@1.0", "ECU heartbeat lost"),
    ("estop@1.0", "e-stop"),
    ("perception@1.0", "perception raised"),
])
def test_fault_halts_within_100ms_with_cause(rig, spec: str, cause: str) -> None:
    r = run_closed_loop(_opts(spec), rig=rig, perception=cruise)
    f = r.report["faults"][0]
    assert r.report["final_state"] == HALTED
    assert cause in f["halt_cause"]
    # first command set with ENABLE, throttle 0 and brake > 0 on the bus after the fault
    assert f["halt_on_bus_ms"] is not None and f["halt_on_bus_ms"] <= 100.0
    # and the kart's actuators follow (after the ECU's actuation delay)
    assert f["actuators_braking_ms"] is not None
    assert f["actuators_braking_ms"] <= 100.0 + 1e3 * r.report["kart"]["actuation_delay_s"]
    later = [s for t, n, s in r.bus_log if n == "ACCEL_CMD" and t > 1.0 + f["halt_on_bus_ms"] / 1e3]
    assert later and all(s["ACCEL_CMD"] == 0 for s in later)


def test_dead_bus_halts_and_the_ecu_brakes_within_100ms(rig) -> None:
    r = run_closed_loop(_opts("deadbus@1.0+0.3"), rig=rig, perception=cruise)
    f = r.report["faults"][0]
    assert r.report["final_state"] == HALTED and "CAN bus error" in f["halt_cause"]
    assert f["halt_t"] - 1.0 <= 0.034                     # the first failed send halts
    # nothing of ours reaches the bus while it is dead: the ECU's command timeout brakes
    assert f["actuators_braking_ms"] is not None and f["actuators_braking_ms"] <= 100.0
    assert any("command timeout" in e["what"] for e in r.report["ecu_events"])
    # when the bus is back, the first of our command sets on it is a halt
    first = next(s for t, n, s in r.bus_log if n == "ACCEL_CMD" and t >= 1.0)
    assert first["ACCEL_CMD"] == 0 and first["ENABLE"] == 1
    assert halt_on_bus(r.bus_log, 1.0) <= 1.3 + 0.034
    assert r.report["can"]["send_errors"] >= 1


def test_lost_boundaries_hold_then_stop_then_halt(rig) -> None:
    fusion = Fusion(LaneConfig())
    calls = [0]

    def lose_after_1s(_c, _l, _r):
        calls[0] += 1
        centre = 0.0 if calls[0] < 30 else None
        return _Decision(fusion(centre, "scripted" if centre is not None else "no boundary"))

    dcfg = DriveConfig(no_steer_s=0.5)
    r = run_closed_loop(_opts(max_time=3.0), drive_cfg=dcfg, rig=rig, perception=lose_after_1s)
    src = list(r.series["source"])
    k = src.index("hold")
    assert src[k:k + 5] == ["hold"] * 5 and src[k + 5] == "stop"  # seed: a few frames, then stop
    assert r.report["final_state"] == HALTED
    assert "no valid steer" in r.report["transitions"][-1]["cause"]


def test_steer_and_steer_rate_are_limited(rig) -> None:
    k = [0]

    def bang(_c, _l, _r):
        k[0] += 1
        return _Decision(SteerCommand(5.0 if (k[0] // 10) % 2 else -5.0, 0.3, "centre", "x"))

    dcfg = DriveConfig(steer_rate_per_s=3.0)
    r = run_closed_loop(_opts(max_time=2.0), drive_cfg=dcfg, rig=rig, perception=bang)
    eng = r.series["state"] == ENGAGED
    s = r.series["steer"][eng]
    assert np.all(np.abs(s) <= 1.0)
    assert np.max(np.abs(np.diff(s))) <= 3.0 * (1 / 30 + 2e-6)  # ticks on a 1 us grid
    rad = [v["STEER_CMD"] for _, n, v in r.bus_log if n == "STEER_CMD"]
    assert max(abs(x) for x in rad) <= dcfg.max_wheel_rad + 1e-4
    rates = [v["ROTATION_RATE"] for _, n, v in r.bus_log if n == "STEER_CMD"]
    assert rates == pytest.approx([dcfg.rotation_rate_rad_s] * len(rates), abs=1e-3)


def test_sender_runs_at_the_processing_rate(rig) -> None:
    r = run_closed_loop(_opts(max_time=2.0), rig=rig, perception=cruise)
    t = np.array([t for t, n, _ in r.bus_log if n == "STEER_CMD"])
    dt = np.diff(t)
    assert len(t) == r.report["ticks"]                    # one command set per processed frame
    assert np.allclose(dt, 1 / 30, atol=1e-6)


def test_latest_slot_and_grabber_keep_only_the_newest_frame() -> None:
    clock = [0.0]
    frames = iter(range(100))
    g = Grabber("centre", lambda: np.full((4, 4, 3), next(frames), np.uint8), lambda: clock[0])
    for i in range(10):
        clock[0] = i * 0.01
        assert g.run()
    item = g.slot.get()
    assert item.seq == 10 and int(item.value[0, 0, 0]) == 9 and item.t == pytest.approx(0.09)
    s = LatestSlot()
    assert s.get() is None


def test_bounded_queue_drops_instead_of_blocking() -> None:
    q = BoundedQueue(2)
    assert q.offer(1) and q.offer(2) and not q.offer(3)
    assert q.dropped == 1 and len(q) == 2
    assert q.take(0) == 1


def test_engage_refused_without_ecu_heartbeat() -> None:
    from lanefollow.can import CanLink

    bus = open_bus("virtual:test-ctl-noecu")
    g = Grabber("centre", lambda: np.zeros((4, 4, 3), np.uint8), lambda: 0.0)
    g.run()
    c = Controller(cruise, {"centre": g}, CanLink(bus, KartCodec()), DriveConfig(), lambda: 0.0)
    try:
        assert not c.engage()
        assert c.state == DISENGAGED and "no ECU heartbeat" in c.events[-1][1]
    finally:
        bus.shutdown()


def test_threaded_loop_runs_and_halts_on_stop() -> None:
    """The kart-side runner: grabber threads, watchdog thread, fixed-rate control loop."""
    import time

    from lanefollow.can import CanLink

    bus = open_bus("virtual:test-ctl-threads")
    g = Grabber("centre", lambda: (time.sleep(0.01), np.zeros((4, 4, 3), np.uint8))[1],
                time.monotonic)
    cfg = DriveConfig(require_heartbeat=False)
    c = Controller(cruise, {"centre": g}, CanLink(bus, KartCodec()), cfg, time.monotonic)
    loop = ThreadedLoop(c)
    th = threading.Thread(target=loop.run, kwargs={"duration_s": 0.6})
    th.start()
    time.sleep(0.2)
    assert c.engage()
    th.join(timeout=5)
    try:
        assert loop.ticks >= 5
        assert c.state == HALTED and c.transitions[-1].cause == "controller stopped"
        assert g.frames >= 5
    finally:
        bus.shutdown()


def test_bad_fault_specs() -> None:
    for bad in ("stall@x", "melt@3", "stall:rear@2", "deadbus@1+0"):
        with pytest.raises(LaneError):
            parse_fault(bad)
    f = parse_fault("blind:centre@4+1")
    assert (f.kind, f.camera, f.t, f.duration) == ("blind", "centre", 4.0, 1.0)


def test_steer_trim_integrates_the_perceived_offset() -> None:
    """10 cm left of the centre seen for 1.8 s: trim = ki * 10 cm * 1.8 s (steer right);
    not integrated from an off-track decision; clamped at trim_max."""
    from types import SimpleNamespace

    # 8x8 blank frames: lines at x = 1 and x = 7 put the image centre (3.5) 0.5 px = 10 cm
    # left of the lane centre (4.0) for a 120 cm lane (6 px)
    lines = SimpleNamespace(left=(1.0, 7.0, 1.0, 0.0), right=(7.0, 7.0, 7.0, 0.0))

    def seen(source: str):
        def decide(_c, _l, _r):
            return SimpleNamespace(command=SteerCommand(0.0, 0.3, source, "x"), tracked=lines)
        return decide

    cfg = DriveConfig()
    r = run_closed_loop(_opts(max_time=2.0), drive_cfg=cfg, perception=seen("centre"))
    engaged_s = 2.0 - 0.2
    assert r.report["steer_trim_final"] == pytest.approx(cfg.trim_ki * 10 * engaged_s, rel=0.05)
    assert r.series["steer"][-1] == pytest.approx(r.report["steer_trim_final"], abs=1e-3)
    side = run_closed_loop(_opts(max_time=2.0), perception=seen("offtrack-left"))
    assert side.report["steer_trim_final"] == 0.0
    fast = DriveConfig(trim_ki=0.05)
    clamp = run_closed_loop(_opts(max_time=2.0), drive_cfg=fast, perception=seen("centre"))
    assert clamp.report["steer_trim_final"] == pytest.approx(fast.trim_max)


def test_collector_pacer_freezes_once_per_period_and_releases() -> None:
    assert gc.get_freeze_count() == 0
    p = CollectorPacer(1.0)
    try:
        p.after_tick(10.0)
        first = gc.get_freeze_count()
        assert first > 0 and p.freezes == 1
        p.after_tick(10.5)          # inside the period: nothing
        assert p.freezes == 1
        p.after_tick(11.0)
        assert p.freezes == 2
    finally:
        p.release()
    assert gc.get_freeze_count() == 0 and p.freezes == 0
    off = CollectorPacer(0.0)
    off.after_tick(0.0)
    off.after_tick(5.0)
    assert off.freezes == 0 and gc.get_freeze_count() == 0


def test_gc_freeze_setting_is_checked() -> None:
    assert DriveConfig(gc_freeze_s=0).gc_freeze_s == 0
    for bad in (-1.0, float("nan")):
        with pytest.raises(LaneError, match="gc_freeze_s"):
            DriveConfig(gc_freeze_s=bad)

"""Reporting on a finished closed-loop run (:func:`lanefollow.closedloop.run_closed_loop`).

:func:`build_result` turns the run's per-tick rows, ECU rows, bus log and controller into a
:class:`SimResult`: the report dict (lateral deviation against the ground truth, off-track
events, laps, latency, decision sources, transitions, CAN counts, one entry per injected fault)
and the per-tick series. :func:`halt_on_bus` finds the first halting command set on the bus;
:func:`plot_report` draws a run. Nothing here runs the loop.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lanefollow.controller import ENGAGED, HALTED, percentile
from lanefollow.evaluate import ideal_steer

if TYPE_CHECKING:
    from lanefollow.can import CanLink
    from lanefollow.closedloop import Fault, SimOptions
    from lanefollow.config import LaneConfig
    from lanefollow.controller import Controller
    from lanefollow.drive_config import DriveConfig

# the per-tick row of run_closed_loop, column by column
TICK_COLUMNS = ("t", "offset_m", "heading_err_rad", "curvature", "speed", "x", "y", "yaw",
                "off_track", "steer", "throttle", "brake", "latency_ms", "compute_ms",
                "new_frame")


@dataclass
class SimResult:
    report: dict[str, Any]
    series: dict[str, np.ndarray]      # per control tick
    transitions: list[Any]
    bus_log: list[tuple[float, str, dict[str, float]]]
    ecu_events: list[tuple[float, str]]
    kart_log: dict[str, np.ndarray]    # per ECU step: t, throttle, brake (what the actuators do)


def build_result(opts: SimOptions, dcfg: DriveConfig, lcfg: LaneConfig, ctl: Controller,
                 rows: list, ecu_rows: list, bus_log: list, ecu_events: list, off_events: int,
                 laps_done: int, lap_time: float, wall: float, link: CanLink) -> SimResult:
    """The report and series of a finished run: ``rows`` are the per-tick rows
    (:data:`TICK_COLUMNS`), ``ecu_rows`` (t, throttle, brake) per ECU step, ``wall`` the run's
    wall time in seconds, ``lcfg`` the lane settings that steered."""
    cols = TICK_COLUMNS
    a = np.array(rows, dtype=np.float64).reshape(-1, len(cols))
    series = {c: a[:, i] for i, c in enumerate(cols)}
    series["ideal"] = ideal_steer(series["curvature"], opts.kart.wheelbase_m,
                                  opts.kart.max_wheel_deg)
    ticks = ctl.ticks
    series["source"] = np.array([r.source for r in ticks])
    series["state"] = np.array([r.state for r in ticks])
    eng = np.array([r.state == ENGAGED for r in ticks], bool)
    after = series["t"] >= opts.engage_at_s
    dev = np.abs(series["offset_m"][after]) * 100.0
    lat = series["latency_ms"][eng] if eng.any() else np.array([])
    comp = series["compute_ms"][eng] if eng.any() else np.array([])
    period_ms = 1e3 / dcfg.rate_hz
    e = np.array(ecu_rows, dtype=np.float64).reshape(-1, 3)
    report: dict[str, Any] = {
        "mae_deviation_cm": round(float(dev.mean()), 3) if len(dev) else math.nan,
        "max_deviation_cm": round(float(dev.max()), 3) if len(dev) else math.nan,
        "off_track_events": int(off_events),
        "laps_completed": int(laps_done),
        "lap_time_s": round(float(lap_time), 3) if math.isfinite(lap_time) else None,
        "dropped_ticks": int(np.sum(comp > period_ms)),
        "latency_ms_p50": round(percentile(lat, 50), 3),
        "latency_ms_p99": round(percentile(lat, 99), 3),
        "steer_method": lcfg.steer_method,   # what steered (the adaptive default may choose)
        "track": opts.track, "direction": opts.direction, "seed": opts.seed,
        "laps": opts.laps, "image_size": [opts.width, opts.height], "nuisances": opts.nuisances,
        "start_offset_cm": round(opts.start_offset_m * 100, 2),
        "start_heading_deg": opts.start_heading_deg,
        "rate_hz": dcfg.rate_hz,
        "sim_time_s": round(float(series["t"][-1]) if len(a) else 0.0, 3),
        "wall_time_s": round(wall, 2),
        "ticks": len(ticks),
        "repeated_frames": int(ctl.repeated_frames),
        "compute_ms_p50": round(percentile(comp, 50), 3),
        "compute_ms_p99": round(percentile(comp, 99), 3),
        "steer_vs_ideal_mae": round(float(np.mean(np.abs(series["steer"][eng]
                                                         - series["ideal"][eng]))), 4)
        if eng.any() else math.nan,
        "decision_sources": dict(Counter(series["source"].tolist())),
        "final_state": ctl.state,
        "steer_trim_final": round(ctl.trim, 4),
        "transitions": [{"t": round(x.t, 4), "from": x.old, "to": x.new, "cause": x.cause}
                        for x in ctl.transitions],
        "events": [{"t": round(t, 4), "what": w} for t, w in ctl.events],
        "ecu_events": [{"t": round(t, 4), "what": w} for t, w in ecu_events],
        "can": link.stats.to_dict(),
        "faults": [_fault_report(f, bus_log, e, ctl) for f in opts.faults],
        "kart": opts.kart.to_dict(), "drive": dcfg.to_dict(),
    }
    kart_log = {"t": e[:, 0], "throttle": e[:, 1], "brake": e[:, 2]}
    return SimResult(report, series, list(ctl.transitions), bus_log, ecu_events, kart_log)


def halt_on_bus(bus_log: list, t0: float) -> float | None:
    """Simulation time of the first command set at or after ``t0`` with ENABLE, throttle 0 and
    brake > 0 on the bus (ACCEL_CMD then BRAKE_CMD of the same set)."""
    accel_zero_t = None
    for t, name, sig in bus_log:
        if t < t0 - 1e-9:
            continue
        if name == "ACCEL_CMD":
            accel_zero_t = t if (sig["ACCEL_CMD"] == 0 and sig["ENABLE"] >= 1) else None
        elif name == "BRAKE_CMD" and accel_zero_t is not None and sig["BRAKE_CMD"] > 0 \
                and sig["ENABLE"] >= 1:
            return t
    return None


def _fault_report(f: Fault, bus_log: list, ecu: np.ndarray, ctl: Controller) -> dict[str, Any]:
    th = halt_on_bus(bus_log, f.t)
    halt_tr = next((x for x in ctl.transitions if x.new == HALTED and x.t >= f.t - 1e-9), None)
    k = np.nonzero((ecu[:, 0] >= f.t - 1e-9) & (ecu[:, 1] == 0) & (ecu[:, 2] > 0))[0] \
        if len(ecu) else []
    return {"kind": f.kind, "camera": f.camera, "t": f.t,
            "duration": f.duration if math.isfinite(f.duration) else None,
            "halt_on_bus_ms": None if th is None else round((th - f.t) * 1e3, 3),
            "actuators_braking_ms": None if len(k) == 0 else round((ecu[k[0], 0] - f.t) * 1e3,
                                                                   3),
            "halt_cause": None if halt_tr is None else halt_tr.cause,
            "halt_t": None if halt_tr is None else round(halt_tr.t, 4)}


def plot_report(res: SimResult, out: Path) -> Path:
    """Steer vs the bicycle model's ideal steer, lateral deviation, decision sources, latency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, r = res.series, res.report
    fig, ax = plt.subplots(4, 1, figsize=(11, 11), sharex=False)
    t = s["t"]
    ax[0].plot(t, s["steer"], lw=0.8, label="sent steer")
    ax[0].plot(t, s["ideal"], lw=0.8, label="ideal (bicycle model)")
    ax[0].set_ylabel("steer (+ right)")
    ax[0].legend(loc="upper right")
    ax[0].set_title(f"closed loop {r['track']} {r['direction']}, {r['steer_method']} steer: MAE "
                    f"{r['mae_deviation_cm']} cm, max {r['max_deviation_cm']} cm, off-track "
                    f"{r['off_track_events']}")
    ax[1].plot(t, s["offset_m"] * 100, lw=0.8, color="k")
    ax[1].axhline(0, color="grey", lw=0.5)
    ax[1].set_ylabel("lateral offset cm (+ right)")
    srcs = sorted(set(s["source"].tolist()))
    for i, name in enumerate(srcs):
        m = s["source"] == name
        ax[2].scatter(t[m], np.full(m.sum(), i), s=3, label=name)
    ax[2].set_yticks(range(len(srcs)), srcs)
    ax[2].set_ylabel("decision source")
    ax[2].set_xlabel("simulation time (s)")
    lat = s["latency_ms"][np.isfinite(s["latency_ms"])]
    ax[3].hist(lat, bins=60, color="tab:purple")
    ax[3].axvline(r["latency_ms_p99"], color="r", lw=1, label=f"p99 {r['latency_ms_p99']} ms")
    ax[3].set_xlabel("camera-to-CAN latency (ms, compute)")
    ax[3].legend()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out)
    return out

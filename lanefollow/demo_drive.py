"""Demo stage "50-drive": the production controller drives the simulated kart in closed loop
(three rendered cameras, virtual CAN bus, simulated ECU) on the demo's UTrack: lateral deviation
against the ground truth, off-track events, decision sources, camera-to-CAN compute latency."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any


def stage(ctx: Any) -> Any:
    from lanefollow.closedloop import SimOptions, plot_report, run_closed_loop
    from vo.demo import DemoSection
    from vo.fileio import atomic_write_json

    t0 = time.perf_counter()
    # A closed-loop run renders three cameras and runs the lane pipeline on every tick
    # (~70 ms of CPU per tick at 848x480 here): a quarter lap (straight + bend entry) keeps the
    # stage well under a minute; --quick (tests) drives 4 m.
    laps = 0.04 if ctx.quick else 0.25
    opts = SimOptions(track="utrack", laps=laps, direction="ccw", seed=1,
                      start_offset_m=0.0, nuisances="default")
    res = run_closed_loop(opts)
    r = res.report
    out = Path(ctx.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "drive_report.json", r)
    fig = plot_report(res, out / "drive_closed_loop.png")
    metrics = {"lateral MAE cm": r["mae_deviation_cm"], "max deviation cm": r["max_deviation_cm"],
               "off-track events": r["off_track_events"], "sim s": r["sim_time_s"],
               "latency p50 ms": r["latency_ms_p50"], "latency p99 ms": r["latency_ms_p99"],
               "dropped ticks": r["dropped_ticks"]}
    srcs = ", ".join(f"{k} {v}" for k, v in sorted(r["decision_sources"].items()))
    md = (f"Closed loop on the UTrack ({laps:g} lap, counter-clockwise, 848x480, default "
          f"nuisances, from the lane centre, engaged at 0.2 s): the controller of `kartvo drive` "
          f"sends ACCEL/BRAKE/STEER_CMD frames ({r['rate_hz']:g} Hz, the processing rate) on a "
          f"virtual CAN bus to the simulated ECU of a kinematic bicycle kart (front-wheel "
          f"misalignment {r['kart']['misalign_deg']} deg, {r['kart']['cross_slope_pct']} % "
          f"cross slope, {r['kart']['actuation_delay_s'] * 1e3:.0f} ms actuation delay).\n\n"
          f"Lateral deviation from the lane centre (ground truth): MAE "
          f"{r['mae_deviation_cm']} cm, max {r['max_deviation_cm']} cm; off-track events "
          f"{r['off_track_events']}. Decision sources: {srcs}. Camera-to-CAN compute latency "
          f"p50 {r['latency_ms_p50']} ms, p99 {r['latency_ms_p99']} ms on this machine "
          f"({r['dropped_ticks']} ticks over the {1e3 / r['rate_hz']:.1f} ms period). "
          f"{r['sim_time_s']} s simulated in {time.perf_counter() - t0:.1f} s. Full laps and "
          f"fault runs: `kartvo drive --sim --report report.json --plot report.png`.\n")
    # a loose guard (the closed-loop tests hold the measured figures): full laps measure
    # 0.9-1.0 cm, the start transient from rest adds a little on short runs
    ok = r["off_track_events"] == 0 and r["mae_deviation_cm"] <= 3.0
    return DemoSection(title="Closed-loop drive (controller + CAN + simulated kart)",
                       markdown=md, metrics=metrics, figures=[fig], ok=ok)

"""Demo stage "50-drive": the production controller drives the simulated kart in closed loop
(three rendered cameras, virtual CAN bus, simulated ECU) on the demo's UTrack: lateral deviation
against the ground truth, off-track events, decision sources, camera-to-CAN compute latency.
Then the same controller drives the small RC car one lap of an indoor tape circuit
(``indoor:white_granite:300``, 160x120 cameras) with the adaptive lane default deciding."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any


def stage(ctx: Any) -> Any:
    from lanefollow.closedloop import SimOptions, run_closed_loop
    from lanefollow.simreport import plot_report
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
    # indoors: the RC car, one lap (--quick: 2 s); tests/lanefollow/test_indoor_drive.py and
    # bench/indoor_drive_bench.py hold its figures (this seed: one lap, 0 off-track)
    t1 = time.perf_counter()
    track = "indoor:white_granite:300"
    ind = run_closed_loop(SimOptions(track=track, steer_method=None, width=None, height=None,
                                     seed=1, laps=1.0, max_time_s=2.0 if ctx.quick else None))
    q = ind.report
    atomic_write_json(out / "drive_indoor_report.json", q)
    fig2 = plot_report(ind, out / "drive_indoor_closed_loop.png")
    metrics.update({"indoor MAE cm": q["mae_deviation_cm"], "indoor max cm": q["max_deviation_cm"],
                    "indoor off-track": q["off_track_events"], "indoor laps": q["laps_completed"]})
    ad = q.get("lane_adaptation") or {}
    md += (f"\nIndoors ({track}: white tape on glossy granite with reflected ceiling lights, "
           f"{q['image_size'][0]}x{q['image_size'][1]} wide-angle cameras 12 cm up, the RC car): "
           f"the adaptive lane default chose the {ad.get('profile', '?')} profile and the "
           f"{q['steer_method']} steer. Lateral MAE {q['mae_deviation_cm']} cm, max "
           f"{q['max_deviation_cm']} cm, {q['off_track_events']} off-track events, "
           f"{q['laps_completed']} lap(s) in {q['sim_time_s']} s simulated "
           f"({time.perf_counter() - t1:.1f} s). `kartvo drive --sim --track "
           f"indoor:STYLE[:SEED]` drives the other styles.\n")
    ok = ok and q["off_track_events"] == 0
    return DemoSection(title="Closed-loop drive (controller + CAN + simulated kart)",
                       markdown=md, metrics=metrics, figures=[fig, fig2], ok=ok)

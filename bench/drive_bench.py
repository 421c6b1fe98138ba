"""Closed-loop controller bench (issue 12).

Two parts, both on the simulated kart with the production controller on a virtual CAN bus:

* ``latency`` (default): one long closed-loop drive (``--minutes`` simulated, 30 FPS, 848x480,
  default nuisances): camera-to-CAN latency p50/p99 (wall time from handing the newest frames to
  perception until the command set is on the bus) and dropped ticks (ticks whose compute took
  longer than the control period). The same run times the bare lane pipeline call inside the
  tick (wall and CPU time of its thread), so the controller's own overhead is a ratio measured
  in the same run and the CPU figures show what an unshared core would give.
* ``random``: ``--runs`` randomized starts (offset +-40 cm, heading +-15 deg, nuisance seed),
  each ``--seconds`` long (three worlds: world-nuisance seeds 1-3; frame nuisances and
  vibration seeded per run), optionally with the centre camera blinded for 1 s (``--blind-at``):
  off-track events (must be 0), the deviation after the start transient, and how often the
  off-track module steered while the centre camera was blind.

    .venv/bin/python bench/drive_bench.py latency --minutes 10
    .venv/bin/python bench/drive_bench.py random --runs 50 --seconds 6 --blind-at 0.3

Measured 2026-12-18 (2 cores shared with other sessions; the load beside each figure). Target
p99 <= 20 ms and 0 dropped ticks: NOT shown on this machine (wall latency at load 7-9 is mostly
waiting for a core); the CPU figures are the load-robust ones.

The issue's figure, ``latency --minutes 10`` at 6c76606 on the quiet machine (nothing else
running, load 1.3-1.8; 18 001 ticks, 627 s wall, real-time factor 0.96): camera-to-CAN latency
p50 12.1 ms, p99 22.6 ms, 28 dropped ticks (target p99 <= 20 ms, 0 dropped: NOT met, close);
main-thread CPU p50 10.0 / p99 18.8 ms, all the pipeline's threads p50 20.5 / p99 35.4 ms (356
ticks whose all-thread CPU exceeds the period: the side-camera worker overlaps the centre);
12 laps, MAE 0.872 cm, 0 off-track events, controller overhead 0.52 ms. The second session's
ten minutes (load 6-8, searching every frame): p50 27.3, p99 81.4 ms, 5 581 dropped.
A second ten-minute run at 0f3082e straight after (quiet, load 1.3-1.9, real-time factor 1.15):
p50 10.4 ms, p99 17.6 ms, 11 dropped ticks; per simulated minute p99 15.7-19.0 ms and 0-3
dropped. The first run's worse figure overlapped the end of another engineer's job in its first
minutes. So over the two runs: p99 17.6-22.6 ms (target 20: met in the quiet one, inside the
spread), dropped 11-28 (target 0: NOT met).

Fifth session (2026-12-18), on a quiet host (load 0.5-2.1: the bench itself):

* ``latency --minutes 10`` at d8cd737 (load 0.5 -> 1.9): p50 10.3, p99 16.2 ms, 2 dropped
  ticks, main-thread CPU p50 8.9 / p99 14.6 ms, MAE 0.870 cm. The same code gave p99 20.4 ms
  and 2 dropped at load ~2.2 in the fourth session: the host's other jobs move p99 by ~4 ms.
* A followed line's fit is not measured a second time when it lies within 2 px of the previous
  frame's line (``boundaries.FOLLOW_REFIT_PX``): main-thread CPU p50 8.7 -> 7.3 ms over two
  simulated minutes. Ten minutes at 77e9e16, seed 1 (load 1.6 -> 2.1): p50 8.8, p99 **15.7
  ms**, **0** dropped, CPU p50 7.5 / p99 14.0 ms, MAE 0.855 cm, 0 off-track. Seed 2 (load
  1.3 -> 2.0): p50 8.9, p99 **16.3 ms**, **1** dropped (tick 17792: 33.6 ms, pipeline CPU 31.6
  ms: a tick with more work, not waiting), MAE 0.839 cm. p99 <= 20 ms: met in both with a 4 ms
  margin; 0 dropped: met in one of two. Seed 3 at de096ec (+ the side cameras' paint test;
  load 1.0 -> 1.9): p50 9.3, p99 **17.8 ms**, **6** dropped (pipeline CPU 35-68 ms in five
  of them: searching ticks), MAE 0.824 cm. So p99 15.7-17.8 ms over three seeds, dropped 0-6.
  Seed 3 tick by tick (instrumented, 3 over the period): the two worst (61.5 and 47.2 ms CPU)
  are ticks where one side is not found at all ("no marking along 12 candidate lines"): the
  band search runs to ``max_fits``, then the followed line and the border-piece search, 22
  marking fits in one tick. A bound on that (fewer candidates for a side the previous frame
  did not have either) would change detections and was not measured.
* What the remaining over-period ticks are (ten minutes of seed 2 tick by tick, instrumented,
  3 over the period): searching ticks with 8-11 marking fits, most of them candidates whose
  marking is found but not straight (1.7-1.9 ms each, rejected after pass 1), and ticks where
  the same fits take twice their usual CPU (6-8 ms a fit, Hough 4-6 ms instead of 2.4: the
  host's other jobs slowing the core, thread CPU included).
* A bound on the marking fits per frame (sixth session, measured and not adopted): the
  controller's detector (prior_first) stopping a frame's search after N fits over both sides
  (a side not found by then stays empty for that frame). Ten simulated minutes have few such
  ticks (seed 3: 10 of 18 001 with 8 or more fits, 4 with 12 or more; seed 2: 6 and 0), but the
  rendered 10 fps recordings as sequences lose detections at every bound tried: F1 at N = 6 /
  8 / 10 / 12 / no bound, ccw-edge 0.9921 throughout, cw-zigzag 0.9802 / 0.9822 / 0.9882 /
  0.9902 / 0.9922, circuit 0.7921 / 0.8311 / 0.8497 / 0.8580 / 0.8883 (its searches find the
  boundary again after up to 41 fits). The over-period ticks of seed 2 had 4-9 fits, so a
  bound that removes them (~6) costs the circuit 0.10 F1.
* ``random --runs 50 --seconds 6 --blind-at 0.3`` at 77e9e16 + the side cameras' paint test
  (lanefollow.offtrack): 0 off-track events, max deviation 38.0 cm (the start), late MAE median
  0.92 cm, the off-track module acted while blind in 16 of 50 runs, 0 halted.

Fourth session (2026-12-18):

* ``latency --minutes 10`` with the garbage-collector pacer, at e2bf1a6 on the quiet machine
  (load 2.2 -> 1.9, the bench itself; 18 001 ticks, 585 s wall, real-time factor 1.03):
  camera-to-CAN latency p50 11.4 ms, p99 **20.6 ms**, **4** dropped ticks (the third session's
  two quiet runs: 17.6 / 22.6 ms, 11 / 28 dropped); main-thread CPU p50 9.7 / p99 17.5 ms, all
  the pipeline's threads p50 19.6 / p99 34.0 ms; 12 laps, MAE 0.872 cm, 0 off-track events,
  controller overhead 0.48 ms. Target p99 <= 20 ms and 0 dropped: NOT met (p99 at the target,
  within the spread of the three quiet runs, 17.6-22.6 ms; dropped 4-28, fewest with the pacer).

* Where the remaining overruns are (three simulated minutes tick by tick on the quiet machine,
  load 1.3-1.9, with the pacer; /tmp diagnostic, not a bench mode): p99 19.0 ms, 1 dropped of
  5 401. The 15 slowest ticks are searching ticks: one side's followed fit was too short, the
  search's first fit too, so 3 rivals were fitted ("best of 4"): 6 marking fits, main-thread
  CPU 24-38 ms (all threads 41-63 ms: the side worker beside it); the ordinary 2-fit tick is
  9.5 ms CPU. Taking the search's first fit without rivals when it lies on the followed line
  (within 0.005 of the width): fits per tick p99.9 6 -> 3.4, but the ccw-edge rendered
  recording's F1 0.9921 -> 0.9901: not kept. With one rival there instead of three
  (``boundaries.PRIOR_RIVALS``): the three rendered recordings' F1 / precision / MAPD
  identical, so kept. Ten quiet minutes at 12c0711 (load 2.3 -> 2.1, real-time factor 1.04):
  p50 11.2 ms, p99 **20.4 ms**, **2** dropped ticks; main-thread CPU p50 9.6 / p99 17.4 ms;
  12 laps, MAE 0.870 cm, 0 off-track. Four quiet ten-minute runs now: p99 17.6 / 22.6 / 20.6
  / 20.4 ms, dropped 11 / 28 / 4 / 2 (target 20 ms / 0: NOT met).
* ``random --runs 50 --seconds 6 --blind-at 0.3`` at bc87c68 (load 2-11, the issue's 50 runs):
  **0 off-track events** in 50 runs (starts +-40 cm, +-15 deg, 1 start rejected for a tyre
  already on the line), max deviation 38.0 cm (the start), late MAE median 0.925 cm; the
  off-track module steered while the centre camera was blind in 16 of 50 runs (in the other
  34 its override was not needed during the blind second: no tyre over a line); 0 halted.
* A cause of dropped ticks that does not depend on the load: CPython's full garbage-collection
  passes. ``gc.callbacks`` timing over two simulated minutes found two full (generation-2)
  passes of 79-132 ms at load 3 (180-186 ms at load 9): each one lands in one tick and makes it
  three or more periods long, at any time. ``lanefollow.parts.CollectorPacer``
  (``drive.gc_freeze_s`` = 1 s, in ``Controller.tick`` after the send) freezes the survivors
  once a second: no full pass in the same two minutes, generation-1 passes 0.2 ms median,
  identical control outputs (steer sum, MAE 0.884 cm). The other cause is the load itself:
  one minute at load ~3 gave 11 dropped ticks in one cluster of 2-fit ticks (main-thread CPU
  at most 18.5 ms, wall up to 53.7 ms: waiting for a core), while the searching ticks (6 fits)
  took 25.5 ms CPU and 29 ms wall at most.

Third session: the controller's detection follows the previous frame's lines
(``LaneDetector(prior_first=True)``, ``LanePipeline``'s default): one marking fit per side while
a boundary is followed, the Hough/candidate search only for a side whose followed fit is not
complete, and no Canny/Hough at all in a frame where both sides are followed
(lanefollow.boundaries). ``--search-every-frame`` runs the old way.

* ``latency --minutes 0.5`` back to back (prior_first / search every frame / prior_first, load
  6.8-7.9): main-thread CPU p50 10.8 / 18.0 / 10.8 ms, p99 21.2 / 46.2 / 19.2 ms; all the
  pipeline's threads p50 15.4 / 24.1 / 15.9 ms, p99 35.7 / 53.2 / 31.3 ms; ticks whose CPU
  alone exceeds the period 19 / 115 / 6; wall latency p50 33.2 / 42.2 / 31.1 ms, p99 85.4 /
  106.8 / 65.4 ms, dropped 447 / 615 / 348 (CPU waiting at this load); MAE 0.81 / 0.88 / 0.81
  cm, 0 off-track events, controller overhead 0.7 ms.
* ``latency --minutes 0.5`` at 12:58 (load 6.2-6.5): wall latency p50 17.7 ms, p99 39.1 ms, 25
  dropped; main-thread CPU p50 9.6 / p99 16.5 ms, all threads p50 13.5 / p99 25.3 ms, 0 ticks
  whose CPU alone exceeds the period; MAE 0.81 cm, 0 off-track events.
* ``latency --minutes 1`` (1 801 ticks, load 7.8-9.0): main-thread CPU p50 10.6 / p99 19.3 ms,
  all threads p50 15.0 / p99 29.1 ms, 10 ticks whose CPU alone exceeds the period; wall latency
  p50 30.8 / p99 59.7 ms, 639 dropped; 1 lap, MAE 0.887 cm, 0 off-track events.
* ``random --runs 10 --seconds 6 --blind-at 0.3`` (load 7-9): 0 off-track events, max
  deviation 35.9 cm, late MAE median 0.935 cm, off-track acted while blind in 2 runs, 0 halted
  (the same summary as before prior_first).
* 601 captured closed-loop ticks replayed through the pipeline (same frames both ways): marking
  fits per tick p99 9 -> 2, max 12 -> 6 (6 in 1 tick, 3 in 4); Hough in 6 of 601 ticks.
* Where the time goes now (thread CPU per tick at load ~12, 300 ticks): pre-processing 2.9 ms
  (CLAHE 1.0, top-hat 0.7 of it: fixed costs, no cheaper equal op found; the separable top-hat
  is identical but slower), two marking fits 4.5 ms each (profiles 0.6, ridge/step centres 1.6,
  straight-part trim 0.8, robust line 0.5: numpy call overhead, not pixels, so fewer profiles
  or a coarse pre-fit would not be cheaper), side camera in the worker thread.
* Not kept: a frame fit budget (at most 4 or 6 fits once a prior exists) lost F1 on the 10 fps
  rendered recordings (budget 4: cw-zigzag 0.9922 -> 0.9701, circuit 0.8883 -> 0.7504); an rms
  pre-check after the first pass (successful fits reach first-pass rms up to 21 px in bends,
  failing ones go down to 1.6 px: no separating threshold); detecting at a reduced width
  (adaptive.ScaledDetector at 640 / 424 px: CPU p50 14.5 / 23.5 ms against 16.4 at 848, more
  failing fits).
* Closed loop with prior_first (seed 1): full laps ccw MAE 0.913 cm (max 2.32), cw 0.983 cm
  (max 2.45), 0 off-track events (documented before: 0.952 / 0.981); 12 % lap from 30 cm:
  intercept 7.857 cm, vanishing 18.596 cm (before 7.867 / 18.616).
* Detection, kart preset, rendered recordings as sequences (search every frame -> prior_first):
  F1 ccw-edge 0.9921 -> 0.9921, cw-zigzag 0.9902 -> 0.9922, circuit 0.8641 -> 0.8883; MAPD
  0.681 -> 0.707, 0.657 -> 0.687, 0.815 -> 0.817 px (tests/lanefollow/test_speed_equivalence.py).

Second session (before prior_first):

* ``latency --minutes 10`` (18 001 ticks, load 6-8 throughout): latency p50 27.3 ms, p99 81.4
  ms, 5 581 ticks over 33 ms; pipeline CPU (main thread) p50 13.4 / p99 35.3 ms, all its threads
  p50 18.1 / p99 44.9 ms, 800 ticks (4.4 %) whose CPU alone exceeds the period; 12 laps, MAE
  0.905 cm, 0 off-track events; controller overhead 0.55 ms.
* ``random --runs 10 --seconds 6 --blind-at 0.3`` before / after that session's changes: 0 / 0
  off-track events, max deviation 35.9 / 35.9 cm, late MAE median 1.085 / 0.935 cm, off-track
  acted while blind in 2 / 2 runs, 0 halted (load ~9).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lanefollow.closedloop import Fault, SimOptions, _Truth, run_closed_loop  # noqa: E402
from lanefollow.controller import percentile  # noqa: E402
from lanefollow.sim import KartParams  # noqa: E402


def over_period(comp: np.ndarray, wall: np.ndarray, cpu: list[float], period: float,
                ) -> str:
    """The ticks whose compute exceeded the period (engaged tick index: tick ms / pipeline
    wall ms / pipeline thread CPU ms): wall well above CPU is waiting for a core, CPU well above
    its usual figure is a slowed core or a tick with more work (a candidate search)."""
    c = np.asarray(cpu[-len(comp):]) if len(comp) else np.asarray(cpu)
    idx = np.flatnonzero(comp > period)[:20]
    return ", ".join(f"{i}: {comp[i]:.1f}/{wall[i]:.1f}/{c[i]:.1f}" for i in idx) or "none"


def latency(args: argparse.Namespace) -> dict:
    from lanefollow.config import load_config
    from lanefollow.pipeline import LanePipeline
    from vo.sim.live import LiveRig

    rig = LiveRig("utrack", args.seed, "default", width=args.width, height=args.height,
                  fps=args.fps)
    cfg = load_config("kart", width=args.width, height=args.height)
    pipe = LanePipeline(cfg, rig.camera("centre"), parallel=not args.sequential,
                        alternate_sides=not args.both_sides,
                        prior_first=not args.search_every_frame)
    bare: list[float] = []
    bare_cpu: list[float] = []
    bare_pcpu: list[float] = []

    def timed(c, left, right):
        t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
        d = pipe.decide(c, left, right)
        bare.append((time.perf_counter() - t0) * 1e3)
        bare_cpu.append((time.thread_time() - c0) * 1e3)
        bare_pcpu.append((time.process_time() - p0) * 1e3)
        return d

    secs = args.minutes * 60.0
    opts = SimOptions(laps=1e6, max_time_s=secs, width=args.width, height=args.height,
                      fps=args.fps, seed=args.seed)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = run_closed_loop(opts, rig=rig, perception=timed, show_progress=True)
    wall = time.perf_counter() - t0
    pipe.close()
    r = res.report
    comp = res.series["compute_ms"][res.series["state"] == "engaged"]
    b = np.asarray(bare[-len(comp):]) if len(comp) else np.asarray(bare)
    out = {"sim_minutes": round(r["sim_time_s"] / 60, 2), "ticks": r["ticks"],
           "latency_ms_p50": r["latency_ms_p50"], "latency_ms_p99": r["latency_ms_p99"],
           "dropped_ticks": r["dropped_ticks"], "period_ms": round(1e3 / args.fps, 2),
           "pipeline_cpu_ms_p50": round(percentile(bare_cpu, 50), 3),
           "pipeline_cpu_ms_p99": round(percentile(bare_cpu, 99), 3),
           "pipeline_cpu_all_threads_ms_p50": round(percentile(bare_pcpu, 50), 3),
           "pipeline_cpu_all_threads_ms_p99": round(percentile(bare_pcpu, 99), 3),
           "ticks_cpu_all_threads_over_period": int(np.sum(np.asarray(bare_pcpu)
                                                          > 1e3 / args.fps)),
           "pipeline_ms_p50": round(percentile(b, 50), 3),
           "pipeline_ms_p99": round(percentile(b, 99), 3),
           "overhead_ms_p50": round(percentile(comp - b[:len(comp)], 50), 3),
           "tick_over_pipeline_p50": round(percentile(comp, 50) / percentile(b, 50), 3),
           "laps": r["laps_completed"], "mae_deviation_cm": r["mae_deviation_cm"],
           "off_track_events": r["off_track_events"], "wall_s": round(wall, 1),
           "realtime_factor": round(r["sim_time_s"] / wall, 3), "final_state": r["final_state"],
           "side_reads": "sequential" if args.sequential else "worker thread",
           "side_cameras": "both every tick" if args.both_sides else "alternating when healthy",
           "detection": ("search every frame" if args.search_every_frame
                         else "prior_first (follow the previous lines, search the rest)"),
           "load_1min_start_end": f"{load0:.2f} / {os.getloadavg()[0]:.2f}",
           "over_period": over_period(comp, b, bare_cpu, 1e3 / args.fps)}
    print("\n| metric | value |\n|---|---|")
    for k, v in out.items():
        print(f"| {k} | {v} |")
    return out


def _start(rng: np.random.Generator, track, offset_max: float, heading_max: float,
           direction: str) -> tuple:
    """A random start whose four tyres are inside the lane lines (rejection sampling: an
    offset of 40 cm with 15 deg towards the line already has the front tyre on it)."""
    from lanefollow.closedloop import start_state

    truth = _Truth(track, 1 if direction == "ccw" else -1, track.ego_lane, KartParams())
    rejected = 0
    while True:
        off = float(rng.uniform(-offset_max, offset_max))
        hd = float(rng.uniform(-heading_max, heading_max))
        st = start_state(track, SimOptions(start_offset_m=off, start_heading_deg=hd,
                                           direction=direction))
        if not truth.tyres_over(st.x, st.y, st.yaw):
            return off, hd, rejected
        rejected += 1


def randomized(args: argparse.Namespace) -> dict:
    from vo.sim.track import load_track

    rng = np.random.default_rng(args.seed)
    track = load_track("utrack")
    rows = []
    for k in range(args.runs):
        direction = "ccw" if k % 2 == 0 else "cw"
        off, hd, rej = _start(rng, track, 0.40, 15.0, direction)
        nseed = int(rng.integers(1, 10_000))
        faults = ()
        if args.blind_at is not None:
            faults = (Fault("blind", args.blind_at, 1.0, "centre"),)
        opts = SimOptions(laps=1e6, max_time_s=args.seconds, start_offset_m=off,
                          start_heading_deg=hd, seed=nseed, world_seed=1 + k % 3,
                          direction=direction,
                          width=args.width, height=args.height, faults=faults)
        t0 = time.process_time()
        res = run_closed_loop(opts)
        r, s = res.report, res.series
        blind = np.zeros(len(s["t"]), bool)
        if faults:
            blind = (s["t"] >= faults[0].t) & (s["t"] < faults[0].t + 1.0)
        src = s["source"]
        acted = int(np.sum(blind & np.char.startswith(src.astype(str), "offtrack")))
        acted_all = int(np.sum(np.char.startswith(src.astype(str), "offtrack")))
        late = s["t"] >= min(4.0, args.seconds * 0.7)
        row = {"run": k, "direction": direction, "nuisance_seed": nseed,
               "start_offset_cm": round(off * 100, 1), "start_heading_deg": round(hd, 1),
               "rejected_starts": rej, "off_track_events": r["off_track_events"],
               "max_deviation_cm": r["max_deviation_cm"],
               "late_mae_cm": round(float(np.mean(np.abs(s["offset_m"][late])) * 100), 2),
               "offtrack_ticks_while_blind": acted, "offtrack_ticks": acted_all,
               "final_state": r["final_state"], "cpu_s": round(time.process_time() - t0, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    off_total = sum(x["off_track_events"] for x in rows)
    summary = {"runs": len(rows), "off_track_events": off_total,
               "runs_with_off_track": sum(x["off_track_events"] > 0 for x in rows),
               "max_deviation_cm": max(x["max_deviation_cm"] for x in rows),
               "late_mae_cm_median": float(np.median([x["late_mae_cm"] for x in rows])),
               "runs_offtrack_acted_while_blind": sum(x["offtrack_ticks_while_blind"] > 0
                                                      for x in rows),
               "halted_runs": sum(x["final_state"] == "halted" for x in rows),
               "rejected_starts": sum(x["rejected_starts"] for x in rows)}
    print("\n| metric | value |\n|---|---|")
    for k, v in summary.items():
        print(f"| {k} | {v} |")
    return {"summary": summary, "runs": rows}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", nargs="?", default="latency", choices=("latency", "random"))
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--seconds", type=float, default=6.0)
    p.add_argument("--blind-at", type=float, default=None)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--width", type=int, default=848)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--sequential", action="store_true",
                   help="latency: read the side cameras after the centre (no worker thread)")
    p.add_argument("--both-sides", action="store_true",
                   help="latency: read both side cameras every tick (no alternation)")
    p.add_argument("--search-every-frame", action="store_true",
                   help="latency: the candidate search on every frame (no prior_first: how "
                        "the controller detected before 2026-12-18's third session)")
    p.add_argument("--json", default=None, help="write the results here")
    args = p.parse_args()
    out = latency(args) if args.mode == "latency" else randomized(args)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Indoor closed-loop bench (issue 13, "the closed loop of the controller issue can drive there").

The production controller drives the small RC car (``lanefollow.sim.RC_CAR``) one lap of indoor
tape circuits (``vo.sim.indoor_live``: ``indoor:STYLE:SEED``, 160x120 cameras, default
nuisances) with the default lane settings (``auto``), for every style x seed given:
MAE / max lateral deviation, off-track events, laps completed, decision sources. ``--centre-only``
switches the side cameras' off-track override off (``offtrack_gain = 0``) to tell the centre
camera's perception + steer apart from the side cameras'. ``render`` times the live rig's
centre-camera render against ``IndoorScene.render`` (same pixels) in one run (CPU time ratio).

    .venv/bin/python bench/indoor_drive_bench.py laps --seeds 200,201 \
        --styles white_granite,blue_tape,dark_tape,road_mat
    .venv/bin/python bench/indoor_drive_bench.py laps --centre-only
    .venv/bin/python bench/indoor_drive_bench.py laps --steer-method intercept
    .venv/bin/python bench/indoor_drive_bench.py render

Re-measured 2026-12-18 (fifth session) at 5793e2c, and at d8cd737 and 8bde475 for the two
laps that differ from the table below (deterministic; identical with and without the side
cameras' paint test of 5793e2c): 12 of 16 laps finish, 13 with 0 off-track events.
  seeds 200/201: 6 of 8 laps (the table below says 7): blue_tape:200 22.9/58.0 1 off halted
  at 8bde475 too (not the 5.0/9.4 lap written there), dark_tape:201 19.0/40.9 1 off, lap
  (not 14.5/25.0 0 off); the other six as below within 0.3 cm (road_mat:201 2.9/7.2 lap).
  seeds 300/301: white_granite 5.5/12.5 and 5.6/17.9 (was 10.1/18.2) 0 off, lap; blue_tape
  10.9/14.9 and 9.8/18.2, dark_tape 11.0/14.9 and 9.8/18.2, 0 off, lap; road_mat 38.7/131 2
  off halted, 14.5/48.7 1 off halted (6 of 8 laps as below).

Measured 2026-12-18 at 8bde475 (issue 13: the side cameras cut reflected ceiling lights sized
by the side image's width and read the channel the adaptive default chose for their side; load
5-7, deterministic), MAE / max cm, off-track events:

  defaults, seeds 200/201 (development): 7 of 8 laps, 7 with 0 off-track (was 2 of 8)
    white_granite 10.4/14.4 0 off, lap | 7.4/15.9 0 off, lap
    blue_tape     5.0/9.4 0 off, lap   | 11.6/26.8 0 off, lap
    dark_tape     10.9/14.7 0 off, lap | 14.5/25.0 0 off, lap
    road_mat      812/1971 1 off       | 2.9/7.2 0 off, lap
  defaults, seeds 300/301 (never tuned on): 6 of 8 laps, 6 with 0 off-track
    white_granite 5.8/12.9 0 off, lap  | 10.1/18.2 0 off, lap
    blue_tape     10.9/14.9 0 off, lap | 9.7/18.2 0 off, lap
    dark_tape     11.0/14.9 0 off, lap | 9.8/18.2 0 off, lap
    road_mat      81.7/262 2 off halted | 14.5/48.7 1 off halted
  What still fails is the centre camera on the road mat: road_mat:200 at 6.3 s takes a white
  line crossing the view ahead in the bend (shallow, ~75 deg from vertical) for the left
  boundary with the right one lost; the vanishing steer with the extreme column for the missing
  side then heads right (+1) and the car leaves the mat (the side override did not recover it).
  On seed 301 of white_granite / blue_tape / dark_tape (a 62 cm lane) the override acts on
  330-365 ticks of ~560 (others 0-73) and those laps finish with 0 off-track: the car is
  often 12 cm or more off centre there (MAE ~10 cm), where the side cameras now see the tape
  (posed probe, white_granite:301, 40 poses: tape seen on 88-95 % of frames at 12 cm off
  centre, 0-2.5 % centred; white_granite:200 centred 2.5/0 %, was 17.5/10 % before the cut).
  --steer-method intercept (auto with the intercept-angle steer, camera model of the rig),
  seeds 200/201: centre only 7 of 8 laps but 7 off-track events (white_granite:200 MAE 43.8
  cm, blue_tape:201 halted); with the side cameras 6 of 8 laps, 16 events. `wide` keeps the
  vanishing steer (the `tape` preset's finding on the real SigsFig drive: the intercept steer
  does not track that steep fish-eye view; test_real_data.py).

Earlier, measured 2026-12-18 at fcd107a (2 cores shared, load 9-12; runs are deterministic, the load
changes wall time only), one lap, seeds 200/201 (never used for tuning), MAE / max cm, off-track:

  defaults (auto, side override on): 2 of 8 laps, both with 0 off-track
    white_granite 345/1209 1 off       | 81/258 1 off halted
    blue_tape     23/117 1 off halted  | 33/96 2 off halted
    dark_tape     6.5/19.8 0 off, lap  | 25/92 2 off halted
    road_mat      4.2/22.1 0 off, lap  | 47/106 1 off halted
  --centre-only (side override off): 5 of 8 laps, 4 with 0 off-track
    white_granite 10.6/14.7 0 off, lap | 7.7/16.7 0 off, lap
    blue_tape     4.6/10.5 0 off, lap  | 19.7/82 2 off halted
    dark_tape     11.0/14.9 0 off, lap | 17.7/39.2 2 off, lap
    road_mat      33.9/88.8 3 off      | 51.4/171 3 off halted

What fails (see the issue-13 report): the side cameras' off-track detector fires on chains of
ceiling-light reflections (5-14 % of centred poses; ~0-5 % with the lights removed) and does not
see dark or coloured tape (white channel), so with it on the car is pushed out in bends; with
it off, the centre camera's detections stay within 0.3-0.8 px of the labels while the
vanishing-point steer (what `auto` picks for 160x120) lets the offset grow to ~10 cm in the
tight bends (no lateral-offset term), until one boundary is mis-detected (12-28 px, blue_tape:201
at -9 cm, -5..-10 deg) and the steer jumps. Render (``render``, load 12): live centre camera
5.0-5.4 ms CPU a frame against 8.9-9.4 ms for IndoorScene.render, ratio 0.56-0.57 (rays and walls
precomputed, only visible reflections drawn).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter

import numpy as np


def laps(args: argparse.Namespace) -> None:
    from lanefollow.closedloop import SimOptions, run_closed_loop
    from lanefollow.config import load_config

    rows = []
    for style in args.styles.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            over_kw: dict[str, object] = {}
            if args.steer_method:
                over_kw["steer_method"] = args.steer_method   # explicit: wins over the profile
            if args.centre_only:
                over_kw["offtrack_gain"] = 0.0
            lane = load_config("auto", **over_kw) if over_kw else None
            t0 = time.process_time()
            r = run_closed_loop(SimOptions(track=f"indoor:{style}:{seed}", steer_method=None,
                                           width=None, height=None, seed=seed,
                                           nuisances=args.nuisances, laps=args.laps),
                                lane_cfg=lane)
            rep = r.report
            s = r.series
            over = np.flatnonzero(s["off_track"] > 0)
            row = {k: rep[k] for k in ("track", "mae_deviation_cm", "max_deviation_cm",
                                       "off_track_events", "laps_completed", "lap_time_s",
                                       "final_state", "steer_method", "decision_sources")}
            row["first_off_track_s"] = round(float(s["t"][over[0]]), 2) if len(over) else None
            if len(over):   # who steered in the 1.5 s before the first tyre over a line
                w = slice(max(0, over[0] - 45), over[0] + 1)
                row["sources_before_off"] = dict(Counter(s["source"][w].tolist()))
            ad = rep.get("lane_adaptation") or {}
            row["channel"] = ad.get("channel")
            row["cpu_s"] = round(time.process_time() - t0, 1)
            rows.append(row)
            print(json.dumps(row), flush=True)
    done = sum(r["laps_completed"] >= args.laps for r in rows)
    print(f"laps completed {done} of {len(rows)}; off-track events "
          f"{sum(r['off_track_events'] for r in rows)}")


def render(args: argparse.Namespace) -> None:
    from vo.sim.indoor_live import IndoorLiveRig

    rig = IndoorLiveRig("indoor:white_granite:3", 1, "none")
    sc = rig.scene
    n = args.frames
    poses = [sc.pose_at(i * sc.length() / n) for i in range(n)]
    t0 = time.process_time()
    for i, (x, y, yaw) in enumerate(poses):
        sc.render(x, y, yaw, frame_seed=i)
    t_scene = time.process_time() - t0
    t0 = time.process_time()
    for i, (x, y, yaw) in enumerate(poses):
        b = rig.pose(x - 0.08 * math.cos(yaw), y - 0.08 * math.sin(yaw), yaw, i)
        rig.render("centre", b, i)
    t_live = time.process_time() - t0
    print(f"{n} frames: IndoorScene.render {t_scene / n * 1e3:.2f} ms CPU, live centre "
          f"{t_live / n * 1e3:.2f} ms CPU (ratio {t_live / t_scene:.2f})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("laps")
    a.add_argument("--styles", default="white_granite,blue_tape,dark_tape,road_mat")
    a.add_argument("--seeds", default="200,201")
    a.add_argument("--laps", type=float, default=1.0)
    a.add_argument("--nuisances", default="default")
    a.add_argument("--centre-only", action="store_true")
    a.add_argument("--steer-method", choices=("intercept", "vanishing"), default=None,
                   help="the centre steer (default: what auto picks, vanishing for 160x120)")
    a.set_defaults(fn=laps)
    b = sub.add_parser("render")
    b.add_argument("--frames", type=int, default=60)
    b.set_defaults(fn=render)
    args = p.parse_args()
    args.fn(args)


if __name__ == "__main__":
    main()

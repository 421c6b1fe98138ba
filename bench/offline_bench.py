"""`kartvo odometry SOURCE --offline` (issue 11): VO, loop search, Sim(3) pose graph and global
bundle adjustment on kitti06 frames 0-50 and on rendered two-lap recordings, with the Sim(3) ATE
after each stage and wall / CPU ms per frame of each stage.

    .venv/bin/python bench/offline_bench.py [--only kitti06,0,1] [--repeat 3]
        [--set vo.KEY=VALUE] [--set map.KEY=VALUE] [--json OUT.json]

Recordings: kitti06 (real images) and the two-lap centre-camera renders of
bench/vo_restart_bench.py (indices into its RECORDINGS; rendered once into the kartvo cache).
The VO runs with the VOConfig defaults (what `kartvo odometry --offline` uses: SIFT+BF) plus
``--set vo.KEY=VALUE``; the stages are the functions the extension calls.

CPU time is this process's (all its threads), wall time the elapsed time: on the shared 2-core
machine wall time depends on the other jobs, so ``uptime`` is printed beside every run. Target:
Sim(3) ATE kitti06 <= 0.024 m, renders <= 0.1 % of the path (COLMAP's, issue 11), <= 60 ms per
frame on 2 cores.

Measured 2026-12-18, SIFT+BF (the defaults), 3 runs each (ATE identical in every run: the
pipeline is deterministic; CPU ms/frame median (range), wall at load 6-9 on the 2 cores):

| recording | revisits, false | Sim(3) ATE m: VO, loops, offline | CPU VO+loops+BA=total | wall |
|---|---|---|---|---|
| kitti06 0-50 | (51 frames) | 0.0249, 0.0249, 0.0232 (0.039 %) | 81+0+7=90 (86-97) | 162-191
| circuit ccw edge s21 | 208/208, 0 | 0.810, 0.231, 0.0977 (0.031 %) | 90+7+6=103 (91-114) | 99-228
| circuit cw zigzag s22 | 159/160, 0 | 0.417, 0.082, 0.0391 (0.012 %) | 87+5+5=96 (88-105) | 94-161
| utrack ccw zigzag s23 | 124/124, 0 | 0.369, 0.070, 0.0245 (0.012 %) | 83+5+7=95 (92-101) | 137-153
| utrack cw centred s24 | 105/105, 0 | 0.242, 0.053, 0.0346 (0.017 %) | 86+5+7=98 (97-104) | 143-158
| utrack cw edge s26 | 93/93, 0 | 0.249, 0.037, 0.0293 (0.014 %) | 87+4+6=97 (91-98) | 137-146

ATE: met everywhere (kitti06 0.0232 <= 0.024 m; renders 0.012-0.031 % <= 0.1 %). Speed: NOT
met; the VO (SIFT extraction ~70 ms CPU per frame in the read-ahead workers, tracking ~25) is
~90 % of the CPU. Loops + BA went from 14 to 7 ms/frame (kitti06) and from 26 to 13 (s21) in
this session (the same ATE; before: 84+5+9 = 98 and 98+17+9 = 124 at load ~10).
Cheaper front ends measured: ORB+BF (``--set vo.features="'orb'"``, 1 run each): 62-65 ms/frame
CPU, but kitti06 ends at 0.229 m (VO 0.060: the BA makes it worse), s22 loses the map (VO
9.6 m, 9 false loops accepted, 2.54 %) and s26 accepts 4 false loops (0.057 %); s21, s23, s24
0.041 / 0.033 / 0.063 %. SIFT with detect_scale 0.5 on the renders: s21 76 ms/frame (0.042 %),
s23 90 (more keyframes: 444 vs 245). On kitti06 ``ba_every=2``, ``refine_matches=False``,
``ba_iterations=3``, ``kf_max_gap=30`` all leave the VO at 79-86 ms/frame CPU.

Third session (2026-12-18, the speed target), kitti06 0-50, VO defaults. Where the time goes,
per frame (CPU at load ~3, per-thread): SIFT extraction 73-76 ms in the two read-ahead workers,
tracking 21 ms on the main thread, BA thread + frame reader ~20, loops 3, global BA 12-13 (LM
passes of 3 + 2 iterations at ~0.08 s each over 13 800 projection factors; the second pass
lowers the error by 2e-4 only). The VO stage's wall time is already about its CPU / 2 (62 ms
wall for 115-120 ms CPU at load 3): both cores are busy, so deeper read-ahead or more workers
cannot gain; the lever is CPU, i.e. the front end, and every front-end change reshuffles the
kitti06 result. That figure is one lottery ticket: the defaults' 0.0232 m becomes 0.0333 /
0.0269 m at a detect width of 630 / 650 px instead of 640 (``--set vo.detect_scale=0.51387``
/ ``0.53018``), and over ``--frames S:51``, S = 0, 2, 4 x those three widths the offline ATE
is 0.019-0.040 m, median 0.023 (4 of 9 above 0.024).

A cheaper front end for --offline, ``--set map.offline_n_features=700 --set
map.offline_detect_width=552`` (SIFT pool 1750 at 0.45 scale on KITTI, 0.65 on the 848 px
renders; MapConfig, off by default): CPU 0.64-0.73x the defaults' (4 alternating pairs in one
process, load ~11: 93-101 vs 134-157 ms/frame; under callgrind, deterministic and serialised:
VO stage 0.65x, VO+loops+BA 0.67x, 39.5e9 -> 32.0e9 instructions with start-up; the
quiet-machine wall was not measured: the machine stayed at load 6-15). Renders (one run
each, load 8-14): s21 0.035 %, s22 0.035 %, s23 0.010 %, s24 0.027 %, s26 0.015 % of the
path (<= 0.1 %: met), revisits 235/241, 196/201, 162/162, 128/128, 126/126, 0 false.
kitti06: 0-50 0.026 m (misses 0.024), and over the same
S x width grid (540/552/565 px) 0.016-0.042 m, median 0.033: worse than the defaults there,
so not the default. (At exactly 0.45 instead of 552/1226 = 0.45024, starts 0-4 gave
0.016-0.021 m: one more sign of the chaos, not a setting.) The smaller image alone (1000
features, 540/552/565 px, same S grid): 0.023-0.059 m, median 0.027. So on kitti06 a smaller
SIFT image costs accuracy beyond the chaos (medians 0.023 / 0.027 / 0.033 m for 640 px /
552 px / 552 px with 700 features), and the speed target is not met with the ATE target.

Fourth session (2026-12-18, 14:24-14:27 UTC), the defaults on the QUIET machine (nothing else
running; load 0.4-0.6 at kitti06, 0.6-2.5 over the renders, the bench's own threads):

| recording | Sim(3) ATE offline | CPU ms/frame VO+loops+BA=total | wall ms/frame |
|---|---|---|---|
| kitti06 0-50, 3 runs | 0.0232 m (0.039 %) each | 76+2+7=85, 74+0+7=80, 79+0+7=86 | 49, 45, 48 |
| circuit ccw edge s21 | 0.0977 (0.031 %), 208/208 revisits, 0 false | 87+6+5=98 | 56 |
| circuit cw zigzag s22 | 0.0391 (0.012 %), 159/160, 0 | 79+4+4=86 | 48 |
| utrack ccw zigzag s23 | 0.0245 (0.012 %), 124/124, 0 | 75+4+6=85 | 49 |
| utrack cw centred s24 | 0.0346 (0.017 %), 105/105, 0 | 73+3+6=83 | 47 |
| utrack cw edge s26 | 0.0293 (0.014 %), 93/93, 0 | 85+3+5=94 | 54 |

So on 2 unshared cores the defaults run at 45-56 ms per frame wall (target <= 60: met on all
six; the third session's 58-74 ms were at load 1.3-1.8, i.e. with another job on a core),
with the ATE targets met (kitti06 0.0232 m <= 0.024, the default's draw; median 0.023 m over
the starts x widths grid above; renders 0.012-0.031 % <= 0.1 %). CPU 80-98 ms/frame: a
machine whose second core is busy will not make 60 ms.

Fifth session (2026-12-18, 18:10-18:13 UTC, load 1.0-2.5: the bench's own threads, nothing
else of ours running), same code path: kitti06 0-50, 3 runs: 0.0232 m, CPU 91 / 83 / 87,
wall 52 / 47 / 48 ms/frame; s21 0.031 % 58 ms, s22 0.012 % 50, s23 0.012 % 52, s24 0.017 %
48, s26 0.014 % 49 (revisits and false loops as above). Over the two quiet sessions: 45-58 ms
per frame wall; the fourth session's busy-host run (15:55 UTC, load ~2 from other sessions,
+40 % CPU per frame for the same work) 64-72 ms on kitti06.

Commands (the lead's figure and the cheaper front end):

    .venv/bin/python bench/offline_bench.py --only kitti06 --repeat 3
    .venv/bin/python bench/offline_bench.py --only kitti06 --repeat 3 \
        --set map.offline_n_features=700 --set map.offline_detect_width=552
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def load() -> str:
    return "load {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def run_one(path: Path, vo_over: dict, map_over: dict, online_vo: bool = False) -> dict:
    from mapping.closure import close_loops
    from mapping.config import MapConfig
    from mapping.loops import find_loops, score_loops
    from mapping.offline import global_bundle_adjustment, offline_vo_config
    from vo.config import VOConfig
    from vo.odometry import run_vo
    from vo.odometry_report import score
    from vo.sources import open_source
    from vo.trajectory import Trajectory

    kw = {"cam": "centre"} if (path / "recording.json").exists() else {}
    src = open_source(path, **kw)
    vcfg = replace(VOConfig(), **vo_over)
    mcfg = replace(MapConfig(), **map_over)
    if not online_vo:        # what `kartvo odometry --offline` runs (--set keys stand)
        vcfg = offline_vo_config(vcfg, src.camera.width, mcfg, set(vo_over))
    n = len(src)
    load0 = load()
    c0, t0 = time.process_time(), time.perf_counter()
    res = run_vo(iter(src), src.camera, vcfg)   # frames read and decoded ahead, as the CLI does
    c1, t1 = time.process_time(), time.perf_counter()
    search = find_loops(res.map, mcfg)
    closed = close_loops(res.map, search.loops, mcfg)
    c2, t2 = time.process_time(), time.perf_counter()
    ba = global_bundle_adjustment(res.map, closed, mcfg)
    c3, t3 = time.process_time(), time.perf_counter()
    gt = src.groundtruth
    ts = res.trajectory.timestamps
    s0 = score(gt, res.trajectory)
    s1 = score(gt, Trajectory(ts, closed.poses))
    s2 = score(gt, Trajectory(ts, ba.poses))
    length = s0.gt.path_length()
    out = {"recording": path.name, "frames": n, "keyframes": len(res.map.keyframes),
           "n_features": vcfg.n_features, "detect_scale": vcfg.detect_scale_for(src.camera.width),
           "path_m": length, "ate_vo": s0.ate_sim3, "ate_loops": s1.ate_sim3,
           "ate_offline": s2.ate_sim3, "pct_offline": 100 * s2.ate_sim3 / length,
           "loops": len(search.loops), "load_before": load0, "load_after": load(),
           "wall_ms": {k: 1000 * v / n for k, v in
                       (("vo", t1 - t0), ("loops", t2 - t1), ("ba", t3 - t2), ("total", t3 - t0))},
           "cpu_ms": {k: 1000 * v / n for k, v in
                      (("vo", c1 - c0), ("loops", c2 - c1), ("ba", c3 - c2), ("total", c3 - c0))}}
    rv = path / "groundtruth" / "revisits.csv"
    if rv.exists():
        import csv

        with open(rv, newline="") as f:
            fr = np.array([int(r["index"]) for r in csv.DictReader(f)], dtype=np.int64)
        sc = score_loops(res.map, search.loops, gt.poses, fr)
        out.update(revisits=sc.revisit_keyframes, found=sc.found, false_loops=sc.false_loops)
    return out


def recordings(only: str | None) -> list[tuple[str, Path]]:
    from vo_restart_bench import RECORDINGS, recording

    from tests.conftest import data_root

    names = ["kitti06"] + [str(i) for i in range(len(RECORDINGS))]
    sel = names[:1] + ["0", "1", "2", "3", "5"] if only is None else only.split(",")
    out = []
    for s in sel:
        if s == "kitti06":
            out.append(("kitti06 0-50", data_root() / "kitti06_vo"))
        else:
            r = RECORDINGS[int(s)]
            out.append((f"{r[0]} {r[1]} {r[2]} {r[3]} fps s{r[4]}", recording(*r)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated: kitti06 and/or indices into "
                                   "vo_restart_bench.RECORDINGS (default kitti06,0,1,2,3,5)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="vo|map.KEY=VALUE")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--online-vo", action="store_true",
                    help="the VO with the online defaults (not --offline's cheaper front end, "
                         "MapConfig.offline_n_features / offline_detect_width)")
    a = ap.parse_args(argv)
    over: dict[str, dict] = {"vo": {}, "map": {}}
    for kv in a.set:
        key, value = kv.split("=", 1)
        sec, name = key.split(".", 1)
        over[sec][name] = ast.literal_eval(value)
    rows = []
    print("| recording | frames | kf | revisits found, false | ATE VO | ATE loops | ATE offline "
          "m (% path) | ms/frame CPU VO+loops+BA=total | wall total | load |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, path in recordings(a.only):
        for _ in range(a.repeat):
            r = run_one(path, over["vo"], over["map"], a.online_vo)
            r["label"] = label
            rows.append(r)
            c, w = r["cpu_ms"], r["wall_ms"]
            lp = (f"{r['found']}/{r['revisits']}, {r['false_loops']}" if "found" in r
                  else f"{r['loops']} loops")
            print(f"| {label} | {r['frames']} | {r['keyframes']} | {lp} | {r['ate_vo']:.4f} | "
                  f"{r['ate_loops']:.4f} | {r['ate_offline']:.4f} ({r['pct_offline']:.3f} %) | "
                  f"{c['vo']:.0f}+{c['loops']:.0f}+{c['ba']:.0f}={c['total']:.0f} | "
                  f"{w['total']:.0f} | {r['load_before']} |", flush=True)
            if a.json:
                a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

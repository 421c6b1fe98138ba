"""VO over rendered two-lap kart recordings (issue 9, section 1): Sim(3) ATE as % of the path,
map restarts and filled frames, for SIFT+BF and ORB+KLT, over recordings covering both tracks,
the three lateral profiles, both directions and 10 / 30 frames/s (seeds the tests do not use).
Recordings are rendered once into the kartvo cache (``vo.demo.cache_dir()``; centre camera
only, ~15-40 s CPU each at 10 frames/s).

    .venv/bin/python bench/vo_restart_bench.py [--only 0,3] [--variants sift+bf,orb+klt]
        [--render-only] [--set KEY=VALUE] [--json OUT.json] [--segments FRAMES]

``--segments 60`` also prints, per stretch of that many frames, the VO's step lengths against the
ground truth's (after the run's Sim(3) scale: 1.0 = right), keyframes, filled frames and the
median PnP inliers: where along the laps the scale moves (issue 9's s29: at a bend facing a
hedge, on both laps, where every frame becomes a keyframe).

Target (issue 9): median <= 0.5 %, worst <= 1 % of the path for each variant.
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vo.config import VOConfig  # noqa: E402
from vo.evaluate import ate  # noqa: E402
from vo.odometry import run_vo  # noqa: E402
from vo.sources import open_source  # noqa: E402

# (track, direction, profile, fps, seed): speed 4 m/s throughout (0.4 m or 0.13 m per frame)
RECORDINGS = [
    ("circuit", "ccw", "edge", 10, 21),
    ("circuit", "cw", "zigzag", 10, 22),
    ("utrack", "ccw", "zigzag", 10, 23),
    ("utrack", "cw", "centred", 10, 24),
    ("circuit", "ccw", "centred", 10, 25),
    ("utrack", "cw", "edge", 10, 26),
    ("circuit", "cw", "edge", 30, 27),
    ("utrack", "ccw", "centred", 30, 28),
    ("circuit", "ccw", "zigzag", 30, 29),
    ("utrack", "cw", "zigzag", 30, 30),
]
VARIANTS = ("sift+bf", "orb+klt")


def recording(track: str, direction: str, profile: str, fps: int, seed: int) -> Path:
    """The two-lap centre-camera recording, rendered into the cache if needed."""
    from vo.demo import cache_dir
    from vo.sim.record import render_recording

    out = cache_dir() / f"vo-bench-{track}-{direction}-{profile}-{fps}fps-s{seed}-2lap"
    if not (out / "COMPLETE").exists():
        render_recording(track=track, laps=2, seed=seed, out=out, fps=fps, speed=4.0,
                         direction=direction, profile=profile, cameras=("centre",),
                         progress=False)
    return out


class _Restarts(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.n = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "map restarted" in record.getMessage():
            self.n += 1


def segment_scales(gt: np.ndarray, est: np.ndarray, sim3_scale: float, kf_frames: np.ndarray,
                   failed: list[int], inliers: list[int], seg: int) -> list[dict]:
    """Per stretch of ``seg`` frames: estimated / true path length (after the Sim(3) scale),
    keyframes, filled frames and median inliers."""
    gt = gt[: len(est)]
    lg = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    le = np.linalg.norm(np.diff(est[:, :3, 3], axis=0), axis=1) * sim3_scale
    kf = np.zeros(len(gt), dtype=bool)
    kf[kf_frames] = True
    bad = np.zeros(len(gt), dtype=bool)
    bad[list(failed)] = True
    inl = np.asarray(inliers)
    out = []
    for a in range(0, len(gt) - 1, seg):
        b = min(a + seg, len(gt) - 1)
        out.append(dict(first=a, last=b, scale=float(le[a:b].sum() / max(lg[a:b].sum(), 1e-12)),
                        keyframes=int(kf[a:b].sum()), filled=int(bad[a:b].sum()),
                        median_inliers=float(np.median(inl[a:b]))))
    return out


def run_one(path: Path, variant: str, read_ahead: bool = True, segments: int = 0,
            **settings) -> dict:
    src = open_source(path, cam="centre")
    features, matcher = variant.split("+")
    h = _Restarts()
    lg = logging.getLogger("vo.odometry")
    lg.addHandler(h)
    old = lg.level
    lg.setLevel(logging.INFO)
    try:
        res = run_vo(list(src), src.camera,
                     VOConfig(features=features, matcher=matcher, **settings),
                     read_ahead=read_ahead)
    finally:
        lg.removeHandler(h)
        lg.setLevel(old)
    gt = src.groundtruth
    r = ate(gt, res.trajectory, "sim3")
    e = r.rmse
    out = dict(recording=path.name, variant=variant, frames=len(gt),
               path_m=gt.path_length(), ate_m=e, ate_pct=100 * e / gt.path_length(),
               restarts=h.n, filled=len(res.stats.failed), keyframes=res.stats.keyframes,
               seconds=res.stats.seconds)
    if segments:
        kf_frames = np.array([k.frame for k in res.map.keyframes], dtype=int)
        out["segments"] = segment_scales(gt.poses, res.trajectory.poses, r.alignment.scale,
                                         kf_frames, res.stats.failed, res.stats.inliers,
                                         segments)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated indices into the recording list")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a VOConfig setting (Python literal), e.g. max_lost=5")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--segments", type=int, default=0, metavar="FRAMES",
                    help="also print the scale per stretch of FRAMES frames")
    a = ap.parse_args(argv)
    extra = {k: ast.literal_eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    sel = (range(len(RECORDINGS)) if not a.only
           else [int(i) for i in a.only.split(",")])
    rows = []
    t0 = time.perf_counter()
    for i in sel:
        path = recording(*RECORDINGS[i])
        if a.render_only:
            print(f"rendered {path.name} ({time.perf_counter() - t0:.0f} s)", flush=True)
            continue
        for v in a.variants.split(","):
            r = run_one(path, v, segments=a.segments, **extra)
            rows.append(r)
            for g in r.get("segments", []):
                print(f"  frames {g['first']:5d}-{g['last']:5d} scale {g['scale']:.3f} "
                      f"keyframes {g['keyframes']:3d} filled {g['filled']} "
                      f"inliers {g['median_inliers']:.0f}")
            print(f"{r['recording']:48s} {v:8s} {r['frames']:5d} fr {r['path_m']:6.1f} m "
                  f"ATE {r['ate_pct']:.3f} % restarts {r['restarts']} filled {r['filled']}"
                  f" ({r['seconds']:.0f} s)", flush=True)
            if a.json:
                a.json.write_text(json.dumps(rows, indent=1))
    for v in a.variants.split(","):
        p = [r["ate_pct"] for r in rows if r["variant"] == v]
        if p:
            print(f"{v}: median {np.median(p):.3f} %, worst {max(p):.3f} % over {len(p)} "
                  "recordings (target: median <= 0.5 %, worst <= 1 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

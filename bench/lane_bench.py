"""ms per 3-camera lane decision at 848x480 against the bare OpenCV primitives, same run.

    .venv/bin/python bench/lane_bench.py [--frames N] [--recording REC]

Baseline: what the seed pipeline costs on ONE full 848x480 frame (grey, CLAHE, Gaussian blur,
dilation, Canny, standard Hough). Ours: the whole decision (centre camera: crop to the ROI,
channel, CLAHE, blur, top-hat, stretch, dilation, Canny, Hough per side, filters, marking fit;
both side cameras on their region of search only; Kalman; steer; fusion).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lanefollow.config import load_config  # noqa: E402
from lanefollow.pipeline import LanePipeline  # noqa: E402


def frames(rec: Path | None, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    if rec is None:
        try:
            from vo.demo import ensure_recording

            rec = ensure_recording(quick=True)
        except Exception as e:  # renderer missing: plain synthetic frames
            print(f"(no recording: {e}; using synthetic frames)")
            from lanefollow.geometry import render_lane_image

            cfg = load_config("kart")
            side = np.full((240, 424, 3), (70, 70, 160), np.uint8)
            return [(render_lane_image(cfg, o, noise=3, seed=i), side, side)
                    for i, o in enumerate(np.linspace(-20, 20, n))]
    out = []
    for i in range(n):
        imgs = [cv2.imread(str(rec / cam / "images" / f"{i % 40:06d}.png"))
                for cam in ("centre", "left", "right")]
        if any(im is None for im in imgs):
            break
        out.append(tuple(imgs))
    return out


def bare_primitives(img: np.ndarray) -> None:
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    grey = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(grey)
    grey = cv2.GaussianBlur(grey, (5, 5), 0)
    grey = cv2.dilate(grey, np.ones((3, 3), np.uint8))
    edges = cv2.Canny(grey, 50, 150)
    cv2.HoughLines(edges, 1, math.pi / 180, 60)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--recording", type=Path, default=None)
    p.add_argument("--preset", default="auto")
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    data = frames(args.recording, args.frames)
    cfg = load_config(args.preset)
    pipe = LanePipeline(cfg)
    for c, left, right in data[:3]:  # warm up
        pipe.decide(c, left, right)
        bare_primitives(c)
    # interleaved: every frame runs each step once in turn, so load from other jobs on the
    # machine hits all steps alike; medians over 3 passes
    steps = {
        "bare": lambda f: bare_primitives(f[0]),
        "centre": lambda f: pipe.detector.detect(f[0]),
        "left": lambda f: pipe.side["left"].read(f[1]),
        "right": lambda f: pipe.side["right"].read(f[2]),
        "all": lambda f: pipe.decide(f[0], f[1], f[2]),
    }
    times: dict[str, list[float]] = {k: [] for k in steps}
    for _ in range(3):
        for f in data:
            for k, fn in steps.items():
                t0 = time.perf_counter()
                fn(f)
                times[k].append((time.perf_counter() - t0) * 1000.0)
    med = {k: statistics.median(v) for k, v in times.items()}
    t_bare, t_all = med["bare"], med["all"]
    t_centre, t_left, t_right = med["centre"], med["left"], med["right"]
    per = times["all"]
    h, w = data[0][0].shape[:2]
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"machine load average (1, 5, 15 min): {load} on {os.cpu_count()} cores")
    print(f"lane decision benchmark, {len(data)} frames, centre {w}x{h}, side "
          f"{data[0][1].shape[1]}x{data[0][1].shape[0]}, 1 OpenCV thread (medians of 3 "
          f"interleaved passes)")
    print(f"{'step':46s} {'ms':>7s} {'x bare':>7s}")
    rows = [("bare OpenCV primitives, 1 camera, full frame", t_bare),
            ("centre camera detection (ROI only)", t_centre),
            ("left camera off-track (ROS only)", t_left),
            ("right camera off-track (ROS only)", t_right),
            ("whole 3-camera decision", t_all)]
    for name, t in rows:
        print(f"{name:46s} {t:7.2f} {t / t_bare:7.2f}")
    ref = 9.5  # ms of the bare primitives on an unloaded core of this machine (the brief)
    print(f"scaled to the reference machine (bare = {ref} ms): whole decision "
          f"~{t_all * ref / t_bare:.1f} ms; target <= 12 ms: "
          f"{'met' if t_all * ref / t_bare <= 12.0 else 'NOT met'} (the ratio is what this run "
          f"measures; other jobs on the machine inflate both)")
    print(f"whole decision per frame: median {statistics.median(per):.2f} ms, "
          f"p90 {np.percentile(per, 90):.2f} ms, max {max(per):.2f} ms (absolute, this run)")
    print(f"preset {args.preset}: whole 3-camera decision {t_all / t_bare:.2f}x the bare chain; "
          f"target <= 1.3x: {'met' if t_all / t_bare <= 1.3 else 'NOT met'}")
    wide(args.frames, args.preset)
    return 0


def wide(n: int, preset: str) -> None:
    """The adaptive default on small wide-angle frames (rendered indoor scenes, 160x120)."""
    from lanefollow.boundaries import LaneDetector
    from vo.sim.indoor import IndoorScene

    imgs = []
    for style in ("white_granite", "blue_tape", "road_mat"):
        sc = IndoorScene(style, seed=7)
        imgs += [sc.render(*sc.pose_at(i * sc.length() / n)) for i in range(n)]
    det = LaneDetector(load_config(preset))
    for im in imgs[:3]:
        det.detect(im)
        bare_primitives(im)
    times: dict[str, list[float]] = {"bare": [], "auto": []}
    for _ in range(3):
        for im in imgs:
            for k, fn in (("bare", bare_primitives), ("auto", det.detect)):
                t0 = time.perf_counter()
                fn(im)
                times[k].append((time.perf_counter() - t0) * 1000.0)
    tb, ta = (statistics.median(times[k]) for k in ("bare", "auto"))
    print(f"wide-angle 160x120 ({len(imgs)} rendered indoor frames, preset {preset}): bare chain "
          f"{tb:.3f} ms, centre detection {ta:.3f} ms = {ta / tb:.2f}x (one camera; channel "
          f"re-checks every 50 frames included)")


if __name__ == "__main__":
    raise SystemExit(main())

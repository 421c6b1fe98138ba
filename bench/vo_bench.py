"""VO speed benchmark: ms/frame of each variant at 1226×370 (KITTI 06) and 848×480 (the same
frames resized to the kart camera's size), next to the bare OpenCV calls each variant is made
of, measured in the same run:

- descriptor variants: ``detectAndCompute`` with the same feature count on the full image, then
  ``knnMatch`` (k=2) of consecutive frames with cv2.BFMatcher / cv2.FlannBasedMatcher;
- KLT variants: ``detect`` plus one ``calcOpticalFlowPyrLK`` per frame for the same number of
  points.

The naive loop (SIFT 3000 features, brute-force knn of every pair) is timed as the reference
the budget is about. ATE (Sim(3)) is printed so speed is compared at equal accuracy.

    .venv/bin/python bench/vo_bench.py [--frames 51] [--variants sift+bf,orb+klt]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vo.config import VOConfig  # noqa: E402
from vo.evaluate import ate  # noqa: E402
from vo.odometry import run_vo  # noqa: E402
from vo.sources import open_source  # noqa: E402

DATA = Path(os.environ.get("KARTVO_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
VARIANTS = ["sift+bf", "sift+flann", "sift+klt", "orb+bf", "orb+flann", "orb+klt"]


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def bare_descriptor_ms(images: list[np.ndarray], kind: str, matcher: str, n: int) -> float:
    det = cv2.SIFT_create(nfeatures=n) if kind == "sift" else cv2.ORB_create(nfeatures=n)
    if matcher == "bf":
        m = cv2.BFMatcher(cv2.NORM_HAMMING if kind == "orb" else cv2.NORM_L2)
    elif kind == "orb":
        m = cv2.FlannBasedMatcher(dict(algorithm=6, table_number=6, key_size=12,
                                       multi_probe_level=1), dict(checks=32))
    else:
        m = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=32))
    t0 = time.perf_counter()
    prev = None
    for img in images:
        _, d = det.detectAndCompute(img, None)
        if prev is not None and d is not None and len(d) > 2 and len(prev) > 2:
            m.knnMatch(d, prev, k=2)
        prev = d
    return 1000 * (time.perf_counter() - t0) / len(images)


def bare_klt_ms(images: list[np.ndarray], kind: str, n: int) -> float:
    det = cv2.SIFT_create(nfeatures=n) if kind == "sift" else cv2.ORB_create(nfeatures=n)
    t0 = time.perf_counter()
    prev, pts = None, None
    for img in images:
        kps = det.detect(img, None)
        if prev is not None and pts is not None and len(pts):
            cv2.calcOpticalFlowPyrLK(prev, img, pts, None, winSize=(21, 21), maxLevel=3)
        pts = np.float32([k.pt for k in kps]).reshape(-1, 1, 2)
        prev = img
    return 1000 * (time.perf_counter() - t0) / len(images)


def naive_ms(images: list[np.ndarray]) -> float:
    return bare_descriptor_ms(images, "sift", "bf", 3000)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a VOConfig setting (repeatable), e.g. --set klt_window=11")
    ap.add_argument("--sizes", default="1226x370,848x480")
    args = ap.parse_args(argv)
    import ast

    overrides = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        try:
            overrides[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            overrides[k] = v
    src = open_source(DATA / "kitti06_vo", max_frames=args.frames)
    frames = list(src)
    gt = src.groundtruth
    sizes = {k: v for k, v in {"1226x370": None, "848x480": (848, 480)}.items()
             if k in args.sizes.split(",")}
    print(f"# VO bench: kitti06_vo, {len(frames)} frames; cv2 threads {cv2.getNumThreads()}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
          + (f"; settings {overrides}" if overrides else ""))
    for label, size in sizes.items():
        cam = src.camera
        imgs = [_grey(f.image) for f in frames]
        if size is not None:
            sx, sy = size[0] / cam.width, size[1] / cam.height
            imgs = [cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in imgs]
            from vo.camera import PinholeCamera

            cam = PinholeCamera(cam.fx * sx, cam.fy * sy, (cam.cx + 0.5) * sx - 0.5,
                                (cam.cy + 0.5) * sy - 0.5, size[0], size[1])
        naive = naive_ms(imgs)
        print(f"\n## {label}   (naive SIFT-3000 + BF knn loop: {naive:.1f} ms/frame, "
              f"{1000 / naive:.1f} frames/s)")
        print("| variant | pipeline ms/frame | frames/s | without read-ahead ms/frame | "
              "bare OpenCV ms/frame | ratio | x naive | ATE Sim(3) m |")
        print("|---|---|---|---|---|---|---|---|")
        for v in args.variants.split(","):
            feats, matcher = v.split("+")
            cfg = VOConfig(features=feats, matcher=matcher).replace(**overrides)
            pairs = [(f.timestamp, g) for f, g in zip(frames, imgs, strict=True)]
            res = run_vo(pairs, cam, cfg)
            ms = res.stats.ms_per_frame
            seq = run_vo(pairs, cam, cfg, read_ahead=False)
            if not np.allclose(seq.trajectory.poses, res.trajectory.poses, atol=1e-9):
                print(f"  ({v}: read-ahead changed the result!)")
            if matcher == "klt":
                bare = bare_klt_ms(imgs, feats, cfg.n_features)
            else:
                bare = bare_descriptor_ms(imgs, feats, matcher, cfg.n_features)
            e = ate(gt, res.trajectory, "sim3").rmse
            print(f"| {v} | {ms:.1f} | {1000 / ms:.1f} | {seq.stats.ms_per_frame:.1f} | "
                  f"{bare:.1f} | {ms / bare:.2f} | "
                  f"{naive / ms:.2f} | {e:.3f} |", flush=True)
    print("\nratio = pipeline / bare calls; the pipeline also does the geometry (PnP, "
          "triangulation, sliding-window BA). Pipeline = wall time of run_vo with its "
          "read-ahead threads (descriptor modes: the next two frames' features extracted side "
          "by side while this one is tracked; KLT: the next grey image); 'without read-ahead' "
          "is the same run in one thread (identical poses, checked). Frames are in memory "
          "here, so the read-ahead hides no decoding.")
    return 0


if __name__ == "__main__":
    sys.exit(main())

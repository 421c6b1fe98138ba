"""Rendering speed of the synthetic kart world on ONE core (cv2.setNumThreads(1)).

Prints frames/s for one 848×480 centre camera and for the three-camera rig (centre 848×480 +
two 424×240 side cameras), without and with the default nuisances, and the ratio of each to a
bare ``cv2.warpPerspective`` of the ground atlas to the same 848×480 size, measured in the same
run. Times are process CPU time (one thread), best of three runs, because the machine is
shared. Target: >= 60 frames/s for one camera. Usage: python bench/sim_bench.py [--frames N]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np


def _time(fn, n: int, trials: int = 3) -> float:
    """Seconds per call: the best of ``trials`` runs over ``n`` frames (the machine is shared,
    so the best run is the one least disturbed by other processes), on the process CPU clock."""
    fn(0)  # warm-up
    best = float("inf")
    for _ in range(trials):
        t0 = time.process_time()
        for i in range(n):
            fn(i)
        best = min(best, (time.process_time() - t0) / n)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--track", default="utrack")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    from vo.sim.scene import make_scene

    rows = []
    base = None
    for nz in ("none", "default"):
        t0 = time.perf_counter()
        sc = make_scene(track=args.track, laps=1, seed=1, nuisances=nz, fps=30, speed=2.0)
        build = time.perf_counter() - t0
        n = min(args.frames, len(sc.drive))
        if base is None:
            atlas = sc.world.ground[0]
            Ms = [np.array([[1.0, 0.1, 50.0 + i], [0.02, 1.0, 30.0], [1e-5, 1e-4, 1.0]])
                  for i in range(n)]
            base = _time(lambda i, a=atlas, m=Ms: cv2.warpPerspective(a, m[i], (848, 480)), n)
            rows.append(("bare cv2.warpPerspective 848x480 (BGR atlas)", base, 1.0))
        one = _time(lambda i, sc=sc: sc.render(i, "centre"), n)
        rig = _time(lambda i, sc=sc: [sc.render(i, c) for c in ("centre", "left", "right")], n)
        rows.append((f"centre camera 848x480, nuisances={nz}", one, one / base))
        rows.append((f"three-camera rig, nuisances={nz}", rig, rig / base))
        print(f"(world build for nuisances={nz}: {build:.1f} s, once per track/seed/nuisances)")
    print(f"\n{'what':<48} {'ms/frame':>9} {'frames/s':>9} {'x warp':>7}")
    for name, t, r in rows:
        print(f"{name:<48} {t * 1e3:9.2f} {1 / t:9.1f} {r:7.2f}")


if __name__ == "__main__":
    main()

"""Demo stage: monocular VO (SIFT + BF) on the centre camera of the demo recording, with ATE
against the rendered ground truth, a top-view trajectory plot and a per-frame error plot."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

from vo.demo import DemoContext, DemoSection

# The whole two-lap recording (about 500 frames, ~45 s on 2 cores): a fixed frame count keeps the
# report the same on every machine; the quick demo (tests) takes the first 40.
MAX_FRAMES_QUICK = 40


@dataclass(frozen=True)
class CentreRun:
    """The demo's VO run on the centre camera (SIFT + BF), shared by the later stages (loop
    closure) so the recording is tracked once."""

    source: Any              # the frame source (its ground truth, camera)
    n: int                   # frames tracked
    config: Any              # the VOConfig
    result: Any              # vo.vostats.VOResult (trajectory, stats, map snapshot)
    seconds: float


def centre_run(ctx: DemoContext) -> CentreRun:
    """The centre camera's VO run of this demo, computed on first use."""
    if "centre_vo" not in ctx.results:
        from vo.cliutil import progress
        from vo.config import VOConfig
        from vo.odometry import run_vo
        from vo.sources import open_source

        t0 = time.perf_counter()
        src = open_source(ctx.recording, cam="centre")
        n = min(len(src), MAX_FRAMES_QUICK) if ctx.quick else len(src)
        cfg = VOConfig(features="sift", matcher="bf", max_frames=n)
        res = run_vo(itertools.islice(iter(src), n), src.camera, cfg,
                     progress=lambda it: progress(it, total=n, desc="odometry"))
        ctx.results["centre_vo"] = CentreRun(src, n, cfg, res, time.perf_counter() - t0)
    return ctx.results["centre_vo"]


def stage(ctx: DemoContext) -> DemoSection:
    from vo.odometry_report import plot_errors, plot_trajectories, score

    t0 = time.perf_counter()
    run = centre_run(ctx)
    src, cfg, res = run.source, run.config, run.result
    tr, st = res.trajectory, res.stats
    out = ctx.out / "odometry"
    out.mkdir(parents=True, exist_ok=True)
    tr.save(out / "centre_sift_bf_tum.txt", "tum")
    metrics: dict[str, float | int | str] = {
        "frames": st.frames, "keyframes": st.keyframes, "failures": len(st.failed),
        "ms/frame": round(st.ms_per_frame, 1),
        "median inliers": int(sorted(st.inliers)[len(st.inliers) // 2]) if st.inliers else 0,
    }
    figures = []
    gt = src.groundtruth
    sc = score(gt, tr) if gt is not None else None
    ok = True
    if sc is not None:
        path = sc.gt.path_length()
        metrics["ATE Sim(3) m"] = round(sc.ate_sim3, 3)
        metrics["path m"] = round(path, 1)
        metrics["ATE % of path"] = round(100 * sc.ate_sim3 / max(path, 1e-9), 2)
        metrics["RPE deg/frame"] = round(sc.rpe_rot_deg, 3)
        figures.append(plot_trajectories(out / "trajectory.png", sc.gt, {"SIFT+BF": sc.est_aligned},
                                         f"centre camera, {st.frames} frames: ATE "
                                         f"{sc.ate_sim3:.3f} m (Sim(3))"))
        figures.append(plot_errors(out / "errors.png", sc.gt.timestamps, sc.errors))
        ok = bool(sc.ate_sim3 < 0.05 * max(path, 1e-9))
    else:
        figures.append(plot_trajectories(out / "trajectory.png", None, {"SIFT+BF": tr}))
    md = [
        f"Monocular VO (SIFT on a 4×8 grid, {cfg.n_features} features, BF + ratio "
        f"{cfg.ratio}, keyframes + PnP against triangulated map points, sliding-window BA over "
        f"{cfg.ba_window} keyframes) on the first {st.frames} frames of the centre camera.",
        "",
        f"- keyframes {st.keyframes}, failures {len(st.failed)} (filled by prediction), "
        f"{st.ms_per_frame:.1f} ms/frame",
    ]
    if sc is not None:
        md.append(f"- ATE after Sim(3) alignment: **{sc.ate_sim3:.3f} m** over "
                  f"{sc.gt.path_length():.1f} m of ground truth; RPE {sc.rpe_rot_deg:.3f} "
                  "deg/frame")
    md.append(f"- stage time {time.perf_counter() - t0:.1f} s")
    return DemoSection(title="Visual odometry (centre camera)", markdown="\n".join(md),
                       metrics=metrics, figures=figures, ok=ok)

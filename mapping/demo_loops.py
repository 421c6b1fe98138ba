"""Demo stage "30-loops": loop closure on the two-lap demo recording — the VO's keyframes,
VLAD candidates + geometric verification against the ground-truth revisits, the Sim(3) pose graph
on GTSAM, ATE before/after, a before/after plot with the loop edges and a 3-D view."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from vo.demo import DemoContext, DemoSection


def _revisits(rec, n: int) -> np.ndarray:
    f = rec / "groundtruth" / "revisits.csv"
    if not f.exists():
        return np.zeros(0, dtype=np.int64)
    with open(f, newline="") as fh:
        return np.array([int(r["index"]) for r in csv.DictReader(fh) if int(r["index"]) < n],
                        dtype=np.int64)


def _with_map_priors(run, recording: Path, mapdir: Path, out: Path
                     ) -> tuple[float, float, int]:
    """``kartvo odometry --map MAPDIR --loop-closure``'s extensions applied to the demo's VO
    run (the code the command runs): the metric position error against the ground truth,
    without alignment, from the map alone and with the loops and the map's positions as
    priors, and how many positions were kept."""
    import argparse

    from mapping.odometry_ext import LoopClosureExtension
    from retrieval.odometry_ext import MapScaleExtension
    from vo.commands.odometry import OdometryRun

    args = argparse.Namespace(map=str(mapdir), map_window=40, source=str(recording),
                              out=str(out / "map_loops_tum.txt"), overwrite=True,
                              loop_closure=True, offline=False, save_graph=None, loop_plot=None)
    ext = MapScaleExtension()
    ext.check(args)
    res = run.result
    base = OdometryRun(args=args, source=run.source, config=run.config, result=res,
                       trajectory=res.trajectory, frame_ids=np.arange(len(res.trajectory)))
    on_map = ext.apply(base)
    closed = LoopClosureExtension().apply(on_map)
    gt = run.source.groundtruth.positions

    def err(tr) -> float:
        return float(np.sqrt(np.mean(np.sum((tr.positions - gt) ** 2, axis=1))))

    n_fix = 0 if on_map.fixes is None else len(on_map.fixes.rows)
    return err(on_map.trajectory), err(closed.trajectory), n_fix


def stage(ctx: DemoContext) -> DemoSection:
    from mapping.closure import close_loops
    from mapping.config import MapConfig
    from mapping.g2o import write_g2o
    from mapping.loops import find_loops, score_loops
    from mapping.view import plot_before_after, top_axes, view
    from vo.demo_stage import centre_run
    from vo.odometry_report import score
    from vo.trajectory import Trajectory

    t0 = time.perf_counter()
    out = ctx.out / "loops"
    out.mkdir(parents=True, exist_ok=True)
    run = centre_run(ctx)    # stage 10's VO run (SIFT + BF on the centre camera), not a second one
    src, n, res, t_vo = run.source, run.n, run.result, run.seconds
    snap = res.map
    cfg = MapConfig()
    search = find_loops(snap, cfg)
    closed = close_loops(snap, search.loops, cfg)
    tr = Trajectory(res.trajectory.timestamps, closed.poses)
    write_g2o(out / "keyframe_graph_optimised.g2o", closed.graph, closed.result.poses,
              closed.result.scales)
    tr.save(out / "loop_closed_tum.txt", "tum")
    gt = src.groundtruth
    rev = _revisits(ctx.recording, n)
    metrics: dict[str, float | int | str] = {
        "frames": n, "keyframes": len(snap.keyframes), "candidates verified":
        search.n_candidates, "loops accepted": len(search.loops),
        "loops down-weighted": closed.result.loops.n_downweighted,
        "loop search s": round(search.seconds, 1), "graph s": round(closed.result.seconds, 2),
        "VO s": round(t_vo, 1)}
    figures = []
    ok = True
    md = [f"VO (SIFT + BF) over {n} frames of the centre camera, {len(snap.keyframes)} "
          f"keyframes; every keyframe queried against the keyframes at least "
          f"{cfg.loop_min_separation_s:.0f} s older by VLAD (64 words, trained on the run's "
          f"keyframes), the nearest {cfg.loop_top_k} verified (essential-matrix inliers, then a "
          "Sim(3) from shared triangulated points with reprojection inliers in both images); "
          f"{search.n_candidates} pairs verified, **{len(search.loops)} loops** accepted. "
          f"Sim(3) pose graph (GTSAM, Cauchy on loops): {closed.result.summary()}."]
    if gt is not None:
        s0, s1 = score(gt, res.trajectory), score(gt, tr)
        if s0 is not None and s1 is not None:
            metrics["ATE Sim(3) before m"] = round(s0.ate_sim3, 3)
            metrics["ATE Sim(3) after m"] = round(s1.ate_sim3, 3)
            metrics["ATE after/before"] = round(s1.ate_sim3 / max(s0.ate_sim3, 1e-12), 3)
            md.append(f"- ATE (Sim(3)-aligned): {s0.ate_sim3:.3f} m without loop closure, "
                      f"**{s1.ate_sim3:.3f} m** with it "
                      f"({100 * s1.ate_sim3 / max(s0.ate_sim3, 1e-12):.0f} %), over "
                      f"{s0.gt.path_length():.1f} m of ground truth")
            figures.append(plot_before_after(
                out / "before_after.png", s1.gt.positions, s0.est_aligned.positions,
                s1.est_aligned.positions, closed.loop_pairs,
                title=f"loop closure: ATE {s0.ate_sim3:.3f} -> {s1.ate_sim3:.3f} m",
                axes=top_axes(s1.gt.poses)))
            used, f3d = view([s1.gt.positions, s1.est_aligned.positions],
                             ["ground truth", "loop-closed"], out=out / "view3d.png",
                             loops=[None, closed.loop_pairs], axes=top_axes(s1.gt.poses),
                             renderer="matplotlib")   # report figure: no Open3D start-up
            figures.append(f3d)
            if len(rev):
                ok = ok and s1.ate_sim3 <= 0.4 * s0.ate_sim3
        if len(rev):
            sc = score_loops(snap, search.loops, gt.poses, rev)
            metrics["revisit keyframes"] = sc.revisit_keyframes
            metrics["recall"] = round(sc.recall, 3)
            metrics["false loops"] = sc.false_loops
            md.append(f"- ground-truth revisits at keyframes: {sc.found} of "
                      f"{sc.revisit_keyframes} closed (recall {sc.recall:.2f}); false loops "
                      f"{sc.false_loops}; loop rotation error median "
                      f"{np.median(sc.rot_err_deg) if sc.loops else float('nan'):.3f} deg")
            ok = ok and sc.recall >= 0.9 and sc.false_loops == 0
        else:
            md.append("- this recording has no ground-truth revisits (the quick demo covers "
                      "part of one lap), so there is nothing to close")
    mapdir = ctx.results.get("geomap_lap1")
    if mapdir is not None and gt is not None and len(rev):
        e_map, e_prior, n_fix = _with_map_priors(run, ctx.recording, Path(mapdir), out)
        metrics["map only position error m"] = round(e_map, 3)
        metrics["map + loops position error m"] = round(e_prior, 3)
        md.append(f"- with the lap-1 map of the map stage (`kartvo odometry --map MAP "
                  f"--loop-closure`, the same two extensions on this VO run): position error "
                  f"without any alignment {e_map:.3f} m from the map alone, **{e_prior:.3f} m** "
                  f"with the loops and {n_fix} map positions as priors in the pose graph")
    md.append(f"- stage time {time.perf_counter() - t0:.1f} s (the VO run, {t_vo:.1f} s, is the "
              "odometry stage's)")
    return DemoSection(title="Loop closure (pose graph)", markdown="\n".join(md),
                       metrics=metrics, figures=figures, ok=ok)

"""``kartvo odometry SOURCE --loop-closure [--save-graph DIR] [--offline]``: loops found among the
VO's keyframes (mapping.loops), a Sim(3) pose graph (SE(3) with --camera-height) optimised on
GTSAM (mapping.closure), every frame re-attached to its keyframe; ``--offline`` adds a global
bundle adjustment over all keyframes and map points (mapping.offline)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from mapping import MapError


class LoopClosureExtension:
    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("loop closure (mapping)")
        g.add_argument("--loop-closure", action="store_true",
                       help="close loops: VLAD candidates among the keyframes, geometric "
                            "verification, a GTSAM pose graph; writes the optimised trajectory")
        g.add_argument("--save-graph", metavar="DIR",
                       help="write the keyframe pose graph here (g2o before/after, loops.csv)")
        g.add_argument("--offline", action="store_true",
                       help="loop closure, then a global bundle adjustment over all keyframes "
                            "and map points (slower; for logs)")
        g.add_argument("--loop-plot", metavar="PNG",
                       help="top view before/after loop closure with the loop edges (against "
                            "ground truth where the source has it)")

    def wants(self, args: argparse.Namespace) -> bool:
        return bool(getattr(args, "loop_closure", False) or getattr(args, "offline", False)
                    or getattr(args, "save_graph", None) or getattr(args, "loop_plot", None))

    def check(self, args: argparse.Namespace) -> None:
        if not (args.loop_closure or args.offline):
            raise MapError("--save-graph and --loop-plot need --loop-closure or --offline")
        if args.save_graph:
            d = Path(args.save_graph)
            if d.exists() and not d.is_dir():
                raise MapError("--save-graph needs a folder; this is a file", d)
            parent = d if d.exists() else d.parent
            if not parent.is_dir() or not os.access(parent, os.W_OK):
                raise MapError("cannot create or write the --save-graph folder", d)
        if args.loop_plot:
            from vo.fileio import check_plot_file

            check_plot_file(args.loop_plot, "--loop-plot", inputs=[args.source],
                            overwrite=getattr(args, "overwrite", False))
        _map_config(args)          # [map] settings from --config / --set: bad ones fail now

    def configure(self, args: argparse.Namespace, cfg):
        if cfg.matcher == "klt":
            raise MapError("loop closure needs descriptors: use --matcher bf or flann, not klt")
        return cfg

    def configure_source(self, args: argparse.Namespace, cfg, source):
        """``--offline``: the cheaper front end of ``mapping.offline.offline_vo_config`` for
        this camera, where the user did not set those VO keys."""
        if not getattr(args, "offline", False):
            return cfg
        from mapping.offline import offline_vo_config

        return offline_vo_config(cfg, source.camera.width, _map_config(args), _user_vo_keys(args))

    def apply(self, run):
        from mapping.closure import close_loops
        from mapping.loops import find_loops
        from vo.commands.odometry import replace_trajectory
        from vo.trajectory import Trajectory

        args = run.args
        snap = run.result.map
        if snap is None or len(snap.keyframes) < 2:
            raise MapError("the VO run left fewer than two keyframes: nothing to close")
        cfg = _map_config(args)
        metric = run.config.camera_height is not None
        search = find_loops(snap, cfg)
        positions = keyframe_fixes(snap, getattr(run, "fixes", None)) if cfg.map_priors \
            else None
        closed = close_loops(snap, search.loops, cfg, sim3=not metric, positions=positions)
        res = closed.result
        vo_tr = run.result.trajectory
        lines = [f"loop closure: {len(snap.keyframes)} keyframes, {search.n_candidates} "
                 f"candidates verified, {len(search.loops)} loops accepted "
                 f"({search.seconds:.1f} s); {res.summary()}"]
        poses = closed.poses
        artifacts: dict[str, str] = {}
        what = "loop closure"
        if args.offline:
            from mapping.offline import global_bundle_adjustment

            ba = global_bundle_adjustment(snap, closed, cfg)
            poses = ba.poses
            lines.append(ba.summary())
            what = "loop closure and bundle adjustment"
        tr = Trajectory(vo_tr.timestamps, poses)
        if positions is not None:
            lines.append(f"pose graph held to {len(positions[0])} map positions (priors, "
                         f"sigma {float(np.median(positions[2])):.3f} m): in the map's frame")
        if len(run.trajectory) != len(tr):        # unreadable frames filled by the VO command
            tr, _ = tr.interpolate(run.trajectory.timestamps, max_gap=np.inf, max_dt=np.inf)
        elif positions is None and not np.allclose(run.trajectory.poses, vo_tr.poses):
            # an earlier extension (--map: geo scale and frame) moved the VO's trajectory: keep
            # its frame by a Sim(3) fit of the loop-closed trajectory onto it
            from vo.evaluate import apply_similarity, umeyama

            R, t, s = umeyama(tr.positions, run.trajectory.positions)
            tr = Trajectory(tr.timestamps, apply_similarity(tr.poses, R, t, s))
            lines.append(f"loop-closed trajectory fitted to the earlier extensions' frame "
                         f"(Sim(3), scale {s:.4g})")
        gt = getattr(run.source, "groundtruth", None)
        if gt is not None:
            from vo.odometry_report import score

            s0, s1 = score(gt, run.trajectory), score(gt, tr)
            if s0 is not None and s1 is not None:
                pct = 100 * s1.ate_sim3 / max(s0.ate_sim3, 1e-12)
                lines.append(f"ATE (Sim(3)) without {what} {s0.ate_sim3:.3f} m, with "
                             f"{s1.ate_sim3:.3f} m ({pct:.0f} %)")
        if args.save_graph:
            artifacts.update(save_graph(Path(args.save_graph), closed, search))
        if args.loop_plot:
            artifacts["loop plot"] = str(plot_closure(args.loop_plot, gt, run.trajectory, tr,
                                                      closed.loop_pairs))
        return replace_trajectory(run, tr, *lines, **artifacts)


def keyframe_fixes(snap, fixes) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """An earlier extension's position fixes (``OdometryRun.fixes``: --map) at keyframe rows,
    as (keyframe index, xyz, sigma) for :func:`mapping.closure.close_loops`; None with fewer
    than 3 (they could not fix the frame)."""
    if fixes is None:
        return None
    kf_of_row = {int(kf.frame): n for n, kf in enumerate(snap.keyframes)}
    sel = [i for i, r in enumerate(fixes.rows.tolist()) if int(r) in kf_of_row]
    if len(sel) < 3:
        return None
    idx = np.array([kf_of_row[int(fixes.rows[i])] for i in sel], dtype=np.int64)
    return idx, np.asarray(fixes.xyz)[sel], np.asarray(fixes.sigma)[sel]


def _user_vo_keys(args: argparse.Namespace) -> set[str]:
    """[vo] keys the user set: --preset, --config files, --set."""
    if not hasattr(args, "config"):
        return set()
    from vo.cliutil import settings_from_args

    return {k for layer in settings_from_args(args).layers for k in layer.values.get("vo", {})}


def _map_config(args: argparse.Namespace):
    """MapConfig from the [map] table of --config files and --set map.KEY=VALUE."""
    from mapping.config import MapConfig
    from vo.cliutil import config_from_args

    if not hasattr(args, "config"):
        return MapConfig()
    return config_from_args(args, "map")


def save_graph(folder: Path, closed, search) -> dict[str, str]:
    from mapping.cli_graph import write_loops_csv
    from mapping.g2o import write_g2o

    folder.mkdir(parents=True, exist_ok=True)
    g, res = closed.graph, closed.result
    a = write_g2o(folder / "graph_initial.g2o", g)
    b = write_g2o(folder / "graph_optimised.g2o", g, res.poses, res.scales)
    c = write_loops_csv(folder / "loops.csv", res.loops)
    return {"graph (initial)": str(a), "graph (optimised)": str(b), "loops": str(c)}


def plot_closure(path, gt, before, after, loop_rows: np.ndarray):
    """Before/after top view, each Sim(3)-aligned to the ground truth when there is one."""
    from mapping.view import plot_before_after, top_axes
    from vo.odometry_report import score

    pb, pa = before.positions, after.positions
    g = None
    if gt is not None:
        sb, sa = score(gt, before), score(gt, after)
        if sb is not None and sa is not None and sa.n == len(after):
            g, pb, pa = sa.gt.positions, sb.est_aligned.positions, sa.est_aligned.positions
    ref = gt if g is not None else after
    return plot_before_after(path, g, pb, pa, loop_rows, title=f"{len(loop_rows)} loops",
                             axes=top_axes(ref.poses))

"""``kartvo optimise`` (a stored g2o pose graph -> optimised trajectory) and ``kartvo view``
(trajectories and landmarks in 3-D)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapping import MapError
from vo.cliutil import (
    add_config_options,
    add_overwrite_option,
    apply_common,
    config_from_args,
    make_parser,
)

LOOPS_CSV_HEAD = "i,j,residual_before,residual_after,"  # how --loops-csv files begin


def _check_out(path: str, option: str, args, inputs, kind: str, replaceable) -> Path:
    """Fail before any work if ``path`` cannot be written, is an input, or is an existing file
    that is not an earlier output of this ``kind`` (unless --overwrite)."""
    from vo.fileio import check_output_file

    return check_output_file(path, option, inputs=inputs, overwrite=args.overwrite,
                             replaceable=replaceable, kind=kind)


def optimise_main(argv: list[str]) -> int:
    p = make_parser("optimise", "Optimise a stored pose graph (g2o: VERTEX_SE3:QUAT / "
                    "EDGE_SE3:QUAT, or kartvo's SIM3 variant) and write the trajectory. Edges "
                    "between consecutive vertex ids are odometry; the others are loops and get "
                    "the robust kernel.")
    p.add_argument("graph", help="g2o file")
    p.add_argument("-o", "--out", required=True, help="trajectory file to write")
    p.add_argument("--format", choices=("tum", "kitti"), default="tum",
                   help="tum: 'id x y z qx qy qz qw' with the vertex id as time; kitti: one "
                        "3x4 line per vertex in id order (default tum)")
    p.add_argument("--robust", choices=("cauchy", "huber", "gnc", "none"), default=None,
                   help="kernel on loop edges (default cauchy, see mapping.config.MapConfig)")
    p.add_argument("--method", choices=("lm", "isam2"), default="lm",
                   help="batch Levenberg-Marquardt (default) or incremental ISAM2")
    p.add_argument("--save-graph", help="also write the graph with the optimised vertices (g2o)")
    p.add_argument("--loops-csv", help="write per-loop residuals and weights here (CSV)")
    add_overwrite_option(p)
    add_config_options(p, "map")
    args = p.parse_args(argv)
    apply_common(args)
    from mapping.g2o import read_g2o, write_g2o
    from mapping.posegraph import optimise
    from vo.fileio import loads_as, starts_with
    from vo.trajectory import Trajectory

    ins = [args.graph, *args.config]
    out = _check_out(args.out, "-o", args, ins, "trajectory", loads_as(Trajectory.load))
    if args.save_graph:
        _check_out(args.save_graph, "--save-graph", args, ins, "g2o graph", loads_as(read_g2o))
    if args.loops_csv:
        _check_out(args.loops_csv, "--loops-csv", args, ins, "loops table",
                   starts_with(LOOPS_CSV_HEAD))

    cfg = config_from_args(args, "map")
    g = read_g2o(args.graph)
    method = "gnc" if args.robust == "gnc" else args.method
    res = optimise(g, cfg, method=method, robust=args.robust)
    Trajectory(g.ids.astype(np.float64), res.poses).save(out, args.format)
    lr = res.loops
    print(f"kartvo optimise: {len(g.ids)} vertices, {len(g.edge_i)} edges "
          f"({g.n_loops} loops), {'Sim(3)' if g.sim3 else 'SE(3)'} -> {out} ({args.format})")
    print(f"  {res.summary()}")
    if len(lr.edge):
        print(f"  loop residuals (sigmas): median {np.median(lr.residual_before):.2f} before, "
              f"{np.median(lr.residual_after):.2f} after; down-weighted loops: "
              f"{_pairs(lr.i[lr.downweighted], lr.j[lr.downweighted])}")
    if args.save_graph:
        write_g2o(args.save_graph, g, res.poses, res.scales)
        print(f"  graph: {args.save_graph}")
    if args.loops_csv:
        write_loops_csv(args.loops_csv, lr)
        print(f"  loops: {args.loops_csv}")
    return 0


def write_loops_csv(path: str | Path, lr) -> Path:
    from vo.fileio import atomic_write_text

    rows = [LOOPS_CSV_HEAD + "rot_err_deg,trans_err,weight,downweighted,rejected"]
    for k in range(len(lr.edge)):
        rows.append(f"{int(lr.i[k])},{int(lr.j[k])},{lr.residual_before[k]:.4f},"
                    f"{lr.residual_after[k]:.4f},{lr.rot_err_deg[k]:.4f},{lr.trans_err[k]:.4f},"
                    f"{lr.weight[k]:.4f},{int(lr.downweighted[k])},{int(lr.rejected[k])}")
    return atomic_write_text(path, "\n".join(rows) + "\n")


def _pairs(i: np.ndarray, j: np.ndarray, most: int = 8) -> str:
    if len(i) == 0:
        return "none"
    s = ", ".join(f"{int(a)}-{int(b)}" for a, b in zip(i[:most], j[:most], strict=True))
    return f"{len(i)} ({s}{' ...' if len(i) > most else ''})"


def view_main(argv: list[str]) -> int:
    p = make_parser("view", "Trajectories (TUM or KITTI files) and landmarks (PLY) in 3-D: an "
                    "Open3D window where a display exists, else a PNG (Open3D offscreen, or "
                    "matplotlib where Open3D cannot load or render).")
    p.add_argument("trajectories", nargs="+", metavar="TRAJ", help="trajectory files")
    p.add_argument("--points", help="landmarks to show (PLY)")
    p.add_argument("-o", "--out", help="write a PNG instead of opening a window (default "
                   "without a display: kartvo-view.png)")
    p.add_argument("--gt", help="ground truth: each trajectory is Sim(3)-aligned to it and it is "
                   "drawn too")
    p.add_argument("--export-ply", help="also write all trajectories as a PLY line set")
    p.add_argument("--renderer", choices=("auto", "open3d", "matplotlib"), default="auto")
    add_overwrite_option(p)
    args = p.parse_args(argv)
    apply_common(args)

    from mapping.view import (
        has_display,
        read_ply_points,
        top_axes,
        trajectory_lineset,
        view,
        write_ply,
    )
    from vo.trajectory import Trajectory

    out = args.out
    if out is None and not has_display():
        out = "kartvo-view.png"
    from vo.fileio import check_plot_file, starts_with

    ins = [*args.trajectories, args.points, args.gt]
    if out is not None:
        check_plot_file(out, "-o", inputs=ins, overwrite=args.overwrite)
    if args.export_ply:
        _check_out(args.export_ply, "--export-ply", args, ins, "PLY line set",
                   starts_with("ply\n", b"comment kartvo"))
    trajs = [Trajectory.load(t) for t in args.trajectories]
    labels = [Path(t).name for t in args.trajectories]
    pos = [t.positions for t in trajs]
    axes = top_axes(trajs[0].poses)
    if args.gt:
        from vo.odometry_report import score

        gt = Trajectory.load(args.gt)
        axes = top_axes(gt.poses)
        aligned = []
        for t, lab in zip(trajs, labels, strict=True):
            sc = score(gt, t)
            if sc is None:
                raise MapError(f"{lab} shares fewer than 3 frames with the ground truth", args.gt)
            aligned.append(sc.est_aligned.positions)
            print(f"  {lab}: ATE {sc.ate_sim3:.3f} m (Sim(3)) over {sc.n} frames")
        pos = [gt.positions] + aligned
        labels = ["ground truth"] + labels
    pts = None
    if args.points:
        pts, _ = read_ply_points(args.points)
    if args.export_ply:
        lp, le = trajectory_lineset(pos)
        write_ply(args.export_ply, lp, edges=le)
        print(f"  line set: {args.export_ply}")
    used, written = view(pos, labels, pts, out, renderer=args.renderer, axes=axes)
    print(f"kartvo view: {len(trajs)} trajectories"
          + (f", {len(pts)} points" if pts is not None else "")
          + f" ({used})" + (f" -> {written}" if written else ""))
    return 0

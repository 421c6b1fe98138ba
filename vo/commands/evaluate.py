"""``kartvo eval GT EST [--align sim3|se3|none] [--delta N] [--json OUT]``.

Reads TUM (8 columns) or KITTI (12 columns) files, deciding by the column count. Two TUM files
are associated by timestamp (nearest within ``--max-dt``); otherwise pose i goes with pose i
and the counts must agree (give KITTI files timestamps with ``--gt-times``/``--est-times`` to
associate by time instead).
"""

from __future__ import annotations

import math
from pathlib import Path

from vo.cliutil import add_overwrite_option, apply_common, make_parser
from vo.errors import VOError


def _load(path: str, times: str | None):
    from vo.sources.folder import read_times
    from vo.trajectory import Trajectory, detect_format

    fmt = detect_format(path)
    if fmt == "tum":
        if times:
            raise VOError("--*-times is for KITTI files; this one is TUM (has timestamps)",
                          path)
        return Trajectory.from_tum(path, strict=True), True  # associated by time
    if times:
        return Trajectory.from_kitti(path, read_times(Path(times))), True
    return Trajectory.from_kitti(path), False


def _f(v: float, fmt: str = ".4f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def main(argv: list[str]) -> int:
    p = make_parser("eval", "ATE, RPE and KITTI t_rel/r_rel of an estimated trajectory "
                    "against ground truth (TUM or KITTI files, detected by column count).")
    p.add_argument("gt", help="ground-truth trajectory (TUM or KITTI)")
    p.add_argument("est", help="estimated trajectory (TUM or KITTI)")
    p.add_argument("--align", choices=("sim3", "se3", "none"), default="sim3",
                   help="alignment before the errors (default sim3: monocular VO has no scale)")
    p.add_argument("--delta", type=int, default=1, help="RPE frame delta (default 1)")
    p.add_argument("--max-dt", type=float, default=0.02,
                   help="max timestamp difference for association, s (default 0.02)")
    p.add_argument("--gt-times", help="times.txt for a KITTI ground-truth file")
    p.add_argument("--est-times", help="times.txt for a KITTI estimate file")
    p.add_argument("--json", help="also write the results as JSON here")
    add_overwrite_option(p)
    args = p.parse_args(argv)
    apply_common(args)

    from vo.evaluate import evaluate
    from vo.fileio import atomic_write_json, check_output_file, json_with

    if args.delta < 1:
        raise VOError(f"--delta must be at least 1 frame, got {args.delta}")
    if not (math.isfinite(args.max_dt) and args.max_dt > 0):
        raise VOError(f"--max-dt must be a positive number of seconds, got {args.max_dt}")
    if args.json:
        check_output_file(args.json, "--json", inputs=[args.gt, args.est, args.gt_times,
                                                       args.est_times],
                          overwrite=args.overwrite, replaceable=json_with("gt", "est", "ate"),
                          kind="results file")
    gt, gt_timed = _load(args.gt, args.gt_times)
    est, est_timed = _load(args.est, args.est_times)
    if args.delta >= min(len(gt), len(est)):
        raise VOError(f"--delta {args.delta} needs more poses than the {min(len(gt), len(est))} "
                      "given")
    by = "time" if gt_timed and est_timed else "index"
    if by == "index" and len(gt) != len(est):
        raise VOError(f"{len(gt)} ground-truth poses but {len(est)} estimated ones, and without "
                      "timestamps on both sides they cannot be associated (use TUM files or "
                      "--gt-times/--est-times)", args.est)
    try:
        ev = evaluate(gt, est, args.align, delta=args.delta, max_dt=args.max_dt, by=by)
    except VOError as e:
        raise VOError(e.message, e.path or args.est) from None
    print(f"poses: {ev.n_poses} matched by {by} (gt {len(gt)}, est {len(est)}); "
          f"ground-truth path {ev.gt_length_m:.2f} m")
    print(f"alignment: {ev.align}" + (f" (scale {ev.scale:.6g})" if ev.align == "sim3" else ""))
    a = ev.ate
    print(f"ATE   rmse {_f(a.rmse)} m  mean {_f(a.mean)}  median {_f(a.median)}  "
          f"max {_f(a.max)}")
    print(f"RPE   delta {ev.rpe_delta} frame(s): trans rmse {_f(ev.rpe_trans.rmse)} m  "
          f"rot rmse {_f(ev.rpe_rot_deg.rmse)} deg  ({ev.rpe_trans.count} pairs)")
    print(f"KITTI t_rel {_f(ev.kitti_t_rel, '.3f')} %  r_rel {_f(ev.kitti_r_rel, '.3f')} "
          f"deg/100m  ({ev.kitti_segments} segments)")
    if ev.kitti_note:
        print(f"note: {ev.kitti_note}")
    if args.json:
        try:
            atomic_write_json(args.json, {"gt": str(args.gt), "est": str(args.est),
                                          "associated_by": by, **ev.to_dict()})
        except OSError as e:
            raise VOError(f"cannot write: {e.strerror or e}", args.json) from None
    return 0

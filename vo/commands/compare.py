"""``kartvo compare SOURCE -o DIR``: every feature × matcher variant on one source.

Runs ORB and SIFT with BF, FLANN and KLT (plus RootSIFT+BF and SIFT+BF at ratio thresholds 0.6,
0.8, 0.9) on the same frames and writes DIR/compare.md, DIR/compare.csv (ATE, RPE, matches
before/after the ratio test, inliers, ms/frame) and DIR/trajectories.png (top view, all
variants against the ground truth).
"""

from __future__ import annotations

import csv
import io
import logging
import math
from pathlib import Path

from vo.camera import PinholeCamera
from vo.cliutil import apply_common, make_parser, progress
from vo.commands.odometry import add_vo_options, frames_of, load_config, open_from_args
from vo.config import VOConfig
from vo.errors import VOError
from vo.fileio import atomic_write_text
from vo.trajectory import Trajectory

log = logging.getLogger(__name__)

VARIANTS: list[tuple[str, str, float | None]] = [
    ("orb", "bf", None), ("orb", "flann", None), ("orb", "klt", None),
    ("sift", "bf", None), ("sift", "flann", None), ("sift", "klt", None),
    ("rootsift", "bf", None),
    ("sift", "bf", 0.6), ("sift", "bf", 0.8), ("sift", "bf", 0.9),
]

COLUMNS = ["variant", "features", "matcher", "ratio", "ate_sim3_m", "ate_se3_m", "rpe_trans_m",
           "rpe_rot_deg", "matches_before_ratio", "matches_after_ratio", "median_inliers",
           "keyframes", "failures", "ms_per_frame"]


def variant_name(features: str, matcher: str, ratio: float | None) -> str:
    return f"{features}+{matcher}" + (f" ratio {ratio:g}" if ratio is not None else "")


def run_variants(frames: list, camera: PinholeCamera, base_cfg: VOConfig,
                 gt: Trajectory | None, variants: list[tuple[str, str, float | None]] = VARIANTS,
                 show_progress: bool = True) -> tuple[list[dict], dict[str, Trajectory]]:
    """(rows, aligned trajectories by name) for each variant on ``frames``."""
    import numpy as np

    from vo.odometry import run_vo
    from vo.odometry_report import score

    rows, trajs = [], {}
    for feats, matcher, ratio in variants:
        name = variant_name(feats, matcher, ratio)
        cfg = base_cfg.replace(features=feats, matcher=matcher,
                               ratio=ratio if ratio is not None else base_cfg.ratio)
        it = progress(frames, total=len(frames), desc=name) if show_progress else frames
        res = run_vo(it, camera, cfg)
        st = res.stats
        try:
            sc = score(gt, res.trajectory) if gt is not None else None
        except VOError as e:  # e.g. an estimate that does not move: no ATE for this variant
            log.warning("%s: no ATE (%s)", name, e.message)
            sc = None
        nan = float("nan")
        rows.append({
            "variant": name, "features": feats, "matcher": matcher,
            "ratio": cfg.ratio if matcher != "klt" else nan,
            "ate_sim3_m": sc.ate_sim3 if sc else nan, "ate_se3_m": sc.ate_se3 if sc else nan,
            "rpe_trans_m": sc.rpe_trans if sc else nan,
            "rpe_rot_deg": sc.rpe_rot_deg if sc else nan,
            "matches_before_ratio": float(np.mean(st.matches_before[1:] or [0])),
            "matches_after_ratio": float(np.mean(st.matches_after[1:] or [0])),
            "median_inliers": float(np.median(st.inliers[1:] or [0])),
            "keyframes": st.keyframes, "failures": len(st.failed),
            "ms_per_frame": st.ms_per_frame,
        })
        trajs[name] = sc.est_aligned if sc else res.trajectory
    return rows, trajs


def _fmt(v, nd=3) -> str:
    if isinstance(v, float):
        return "n/a" if math.isnan(v) else f"{v:.{nd}f}"
    return str(v)


def to_markdown(rows: list[dict], title: str) -> str:
    head = ["variant", "ATE Sim(3) m", "ATE SE(3) m", "RPE m/frame", "RPE deg/frame",
            "matches before ratio", "after ratio", "median inliers", "keyframes", "failures",
            "ms/frame"]
    keys = ["variant", "ate_sim3_m", "ate_se3_m", "rpe_trans_m", "rpe_rot_deg",
            "matches_before_ratio", "matches_after_ratio", "median_inliers", "keyframes",
            "failures", "ms_per_frame"]
    nd = {"matches_before_ratio": 0, "matches_after_ratio": 0, "median_inliers": 0,
          "ms_per_frame": 1, "rpe_rot_deg": 3}
    lines = [f"# {title}", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[k], nd.get(k, 3)) for k in keys) + " |")
    lines += ["", "KLT has no ratio test: its 'before/after' are tracks attempted/kept. "
              "ATE is after Sim(3) alignment (monocular scale is arbitrary); SE(3) is "
              "meaningful only with a camera height.", ""]
    return "\n".join(lines)


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (_fmt(v, 6) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def main(argv: list[str]) -> int:
    p = make_parser("compare", "Run every feature x matcher variant (and a ratio sweep) on one "
                    "source; writes compare.md, compare.csv and trajectories.png.")
    add_vo_options(p)
    p.add_argument("-o", "--out", required=True, help="output folder")
    args = p.parse_args(argv)
    apply_common(args)
    from vo.fileio import check_output_dir
    from vo.odometry_report import plot_trajectories

    out = check_output_dir(args.out, "-o", inputs=[args.source])
    base = load_config(args)
    src = open_from_args(args)
    it, n = frames_of(src, base.max_frames)
    frames = list(progress(it, total=n, desc="reading"))
    if not frames:
        raise VOError("the source gave no frames", args.source)
    gt = src.groundtruth
    rows, trajs = run_variants(frames, src.camera, base, gt)
    title = f"kartvo compare: {Path(args.source).name} ({len(frames)} frames)"
    atomic_write_text(out / "compare.md", to_markdown(rows, title))
    atomic_write_text(out / "compare.csv", to_csv(rows))
    from vo.odometry_report import paired

    g = paired(gt, next(iter(trajs.values())))[0] if gt is not None else None
    plot_trajectories(out / "trajectories.png", g, trajs, title)
    width = max(len(r["variant"]) for r in rows)
    print(title)
    for r in rows:
        print(f"  {r['variant']:<{width}}  ATE {_fmt(r['ate_sim3_m'])} m  "
              f"matches {r['matches_before_ratio']:.0f}->{r['matches_after_ratio']:.0f}  "
              f"inliers {r['median_inliers']:.0f}  {r['ms_per_frame']:.1f} ms/frame")
    print(f"  -> {out / 'compare.md'}, {out / 'compare.csv'}, {out / 'trajectories.png'}")
    return 0

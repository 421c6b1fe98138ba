"""``kartvo odometry SOURCE -o OUT.txt``: monocular VO over a frame source.

Writes one pose per input frame (TUM or KITTI format, atomically), prints the run statistics
(frames, keyframes, inliers, matches before/after the ratio test, failures, ms/frame) and, when
the source has ground truth, the Sim(3)-aligned ATE. Settings (:mod:`vo.settings`): defaults of
``VOConfig``, then ``--config FILE.toml`` (section ``[vo]``), then ``--set vo.key=value``, then the
options given here (``--features``, ``--ratio`` ...).

Packages above ``vo`` add options through the ``kartvo.odometry_extensions`` entry points
(:class:`OdometryExtension`: ``--map`` from ``retrieval``, ``--loop-closure`` from ``mapping``), so
this command never imports them.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from vo.cliutil import (
    add_config_options,
    apply_common,
    config_from_args,
    make_parser,
    parse_frames,
    progress,
)
from vo.errors import VOError
from vo.trajectory import Trajectory

if TYPE_CHECKING:
    from vo.config import VOConfig
    from vo.sources import Frame, FrameSource

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PositionFixes:
    """Known positions of some trajectory rows in the frame of the trajectory to be written
    (an extension's, e.g. a geo-tagged map's), for a later extension to hold the poses to."""

    rows: np.ndarray                 # (K,) int64 trajectory rows
    xyz: np.ndarray                  # (K, 3) positions (m)
    sigma: np.ndarray                # (K,) their standard deviations (m)


@dataclass(frozen=True)
class OdometryRun:
    """One ``kartvo odometry`` run as the extensions see it."""

    args: argparse.Namespace
    source: Any                      # the FrameSource
    config: Any                      # the VOConfig the VO ran with
    result: Any                      # vo.vostats.VOResult (trajectory, stats, map snapshot)
    trajectory: Trajectory           # what gets written (an extension may replace it)
    frame_ids: np.ndarray            # source frame index of each trajectory row
    report: tuple[str, ...] = ()     # lines printed after the run
    artifacts: dict[str, str] = field(default_factory=dict)   # name -> file written
    fixes: PositionFixes | None = None   # positions an extension measured (--map)


class OdometryExtension(Protocol):
    """Options a higher package adds to ``kartvo odometry`` (entry-point group
    ``kartvo.odometry_extensions``; instantiated without arguments)."""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def wants(self, args: argparse.Namespace) -> bool: ...

    def check(self, args: argparse.Namespace) -> None: ...

    # optional: ``check_source(args, source)`` - checks that need the opened source (its
    # camera, its length); called before the VO run, like ``check``
    # optional: ``configure_source(args, cfg, source) -> VOConfig`` - settings that depend on
    # the source (e.g. --offline's detect scale for the camera's width); after check_source

    def configure(self, args: argparse.Namespace, cfg: VOConfig) -> VOConfig: ...

    def apply(self, run: OdometryRun) -> OdometryRun: ...


def load_extensions() -> list[OdometryExtension]:
    """The installed extensions in name order; one that cannot load is skipped with a warning
    (the plain VO keeps working)."""
    out = []
    for ep in sorted(entry_points(group="kartvo.odometry_extensions"), key=lambda e: e.name):
        try:
            out.append(ep.load()())
        except Exception as e:  # noqa: BLE001 - a broken plug-in must not break the VO
            log.debug("odometry extension %s unavailable: %s", ep.name, e)
    return out


def add_vo_options(p: argparse.ArgumentParser) -> None:
    """Options shared by `odometry` and `compare` (source selection and VO settings)."""
    p.add_argument("source", help="frame source: a dataset folder, recording, video, ...")
    p.add_argument("--source-type", help="force the source type (see vo.sources.SOURCE_TYPES)")
    p.add_argument("--camera", default=None,
                   help="camera of a multi-camera recording (kart recordings: centre, left, "
                        "right; default centre)")
    p.add_argument("--calib", help="calibration file overriding the source's own")
    add_config_options(p, "vo")
    p.add_argument("--max-frames", type=int, help="use at most N frames")
    p.add_argument("--frames", type=parse_frames, metavar="START:STOP",
                   help="use only these frames (a Python slice of frame positions, e.g. 0:254; "
                        "outputs keep the source's frame indices)")
    p.add_argument("--camera-height", type=float,
                   help="camera height above the ground in metres: metric, drift-free scale "
                        "(KITTI 1.65, the kart 0.19)")


def load_config(args: argparse.Namespace, **overrides: object) -> VOConfig:
    mf = getattr(args, "max_frames", None)
    if mf is not None and mf < 1:
        raise VOError(f"--max-frames must be at least 1, got {mf}")
    # defaults < --config files < --set < the options of this command (vo.settings)
    cfg: VOConfig = config_from_args(args, "vo", max_frames=mf,
                                     camera_height=getattr(args, "camera_height", None),
                                     **overrides)
    return cfg


def open_from_args(args: argparse.Namespace) -> FrameSource:
    from vo.sources import detect_source_type, open_source

    kind = args.source_type or detect_source_type(args.source)
    kw = {}
    if args.camera is not None:
        if kind != "kartlog":
            raise VOError(f"--camera selects a camera of a kart recording; {args.source} is a "
                          f"{kind} source", args.source)
        kw["cam"] = args.camera
    if getattr(args, "frames", None) is not None:
        kw["frames"] = args.frames
    return open_source(args.source, kind, camera=args.calib, **kw)


def check_outputs(args: argparse.Namespace) -> None:
    """-o and --plot can be written (checked before the VO run, not after it)."""
    from vo.fileio import check_output_file, check_plot_file, loads_as

    inputs = [args.source, args.calib, *(getattr(args, "config", None) or [])]
    check_output_file(args.out, "-o", inputs=inputs, overwrite=args.overwrite,
                      replaceable=loads_as(Trajectory.load), kind="trajectory")
    if args.plot:
        check_plot_file(args.plot, "--plot", inputs=inputs, overwrite=args.overwrite)


def frames_of(src: FrameSource, max_frames: int | None) -> tuple[Iterator[Frame], int]:
    n = len(src)
    if max_frames is not None:
        n = min(n, max_frames)
    return itertools.islice(iter(src), n), n


def main(argv: list[str]) -> int:
    p = make_parser("odometry", "Monocular visual odometry: camera trajectory from a frame "
                    "source (one pose per frame).")
    add_vo_options(p)
    p.add_argument("-o", "--out", required=True, help="trajectory file to write")
    p.add_argument("--format", choices=("tum", "kitti"), default="tum",
                   help="trajectory format (default tum)")
    p.add_argument("--features", choices=("orb", "sift", "rootsift"))
    p.add_argument("--matcher", choices=("bf", "flann", "klt"))
    p.add_argument("--ratio", type=float, help="Lowe ratio (default 0.7, range 0.5-0.95)")
    p.add_argument("--plot", help="write a top-view plot of the trajectory here (PNG)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing -o file that is not a trajectory (and a "
                        "--plot file that is not a figure kartvo drew)")
    extensions = load_extensions()
    for ext in extensions:
        ext.add_arguments(p)
    args = p.parse_args(argv)
    apply_common(args)
    active = [ext for ext in extensions if ext.wants(args)]
    for ext in active:
        ext.check(args)

    from vo.odometry import run_vo
    from vo.odometry_report import plot_trajectories, score

    check_outputs(args)
    cfg = load_config(args, features=args.features, matcher=args.matcher, ratio=args.ratio)
    for ext in active:
        cfg = ext.configure(args, cfg)
    src = open_from_args(args)
    for ext in active:
        if hasattr(ext, "check_source"):
            ext.check_source(args, src)   # e.g. a map built from another camera: now, not later
    for ext in active:
        if hasattr(ext, "configure_source"):
            cfg = ext.configure_source(args, cfg, src)
    frames, n = frames_of(src, cfg.max_frames)
    res = run_vo(frames, src.camera, cfg,
                 progress=lambda it: progress(it, total=n, desc="odometry"))
    tr, st = res.trajectory, res.stats
    if len(tr) == 0:
        raise VOError("the source gave no frames", args.source)
    tr, n_filled = fill_unreadable_frames(tr, getattr(src, "requested_timestamps", None))
    run = OdometryRun(args=args, source=src, config=cfg, result=res, trajectory=tr,
                      frame_ids=_frame_ids(src, len(tr)))
    for ext in active:
        run = ext.apply(run)
    tr = run.trajectory
    tr.save(args.out, args.format)
    inl = st.inliers[1:] or [0]
    print(f"kartvo odometry: {st.frames} frames, {st.keyframes} keyframes, "
          f"{cfg.features}+{cfg.matcher} -> {args.out} ({args.format})")
    print(f"  inliers per frame: median {sorted(inl)[len(inl) // 2]}, min {min(inl)}; "
          f"matches before/after ratio test: {sum(st.matches_before) / st.frames:.0f} / "
          f"{sum(st.matches_after) / st.frames:.0f} per frame")
    if n_filled:
        print(f"  unreadable frames: {n_filled} (skipped; their poses interpolated so the output "
              "has one pose per input frame)")
    print(f"  failures: {len(st.failed)}" + (f" (frames {_ranges(st.failed)}, filled by "
                                             "prediction)" if st.failed else ""))
    print(f"  time: {st.ms_per_frame:.1f} ms/frame ({1000 / max(st.ms_per_frame, 1e-9):.1f} "
          "frames/s)")
    if cfg.camera_height is not None:
        print(f"  metric scale from the ground plane: {st.ground_keyframes} plane fits, "
              f"{st.metric_scale:.4g} m per map unit")
    gt = src.groundtruth
    try:
        sc = score(gt, tr) if gt is not None else None
    except VOError as e:  # the trajectory is written; only its score cannot be computed
        sc = None
        print(f"  ATE: n/a ({e.message})")
    if sc is not None:
        extra = f", SE(3) {sc.ate_se3:.3f} m" if cfg.camera_height is not None else ""
        print(f"  ATE (Sim(3)-aligned) {sc.ate_sim3:.3f} m over {sc.gt.path_length():.1f} m "
              f"of ground truth ({sc.n} frames){extra}; RPE {sc.rpe_rot_deg:.3f} deg/frame")
    for line in run.report:
        print(f"  {line}")
    for name, path in run.artifacts.items():
        print(f"  {name}: {path}")
    if args.plot:
        if sc is not None:
            plot_trajectories(args.plot, sc.gt, {f"{cfg.features}+{cfg.matcher}": sc.est_aligned},
                              f"{Path(args.source).name}: ATE {sc.ate_sim3:.3f} m (Sim(3))")
        else:
            plot_trajectories(args.plot, None, {f"{cfg.features}+{cfg.matcher}": tr},
                              f"{Path(args.source).name} (no ground truth, arbitrary scale)")
        print(f"  plot: {args.plot}")
    return 0


def _frame_ids(src: Any, n: int) -> np.ndarray:
    """Source frame index of each of the ``n`` trajectory rows (positions when the source does
    not say)."""
    ids = getattr(src, "frame_indices", None)
    if ids is not None and len(ids) == n:
        return np.asarray(ids, dtype=np.int64)
    return np.arange(n, dtype=np.int64)


def replace_trajectory(run: OdometryRun, trajectory: Trajectory, *lines: str,
                       **artifacts: str) -> OdometryRun:
    """``run`` with a new trajectory to write, report lines and files added (for extensions)."""
    return dataclasses.replace(run, trajectory=trajectory, report=run.report + tuple(lines),
                               artifacts={**run.artifacts, **artifacts})


def _ranges(ids: list[int]) -> str:
    out, start, prev = [], None, None
    for i in ids:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = i
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
    return ", ".join(out[:10]) + (" ..." if len(out) > 10 else "")


def fill_unreadable_frames(tr: Trajectory, requested: np.ndarray | None
                           ) -> tuple[Trajectory, int]:
    """One pose per input frame: poses of frames whose image could not be read (skipped by the
    source) are interpolated between their neighbours (the nearest estimate at the ends), so
    tools that pair KITTI lines by index stay aligned. Returns the trajectory and the count."""
    if requested is None or len(tr) == 0:
        return tr, 0
    req = np.asarray(requested, dtype=np.float64)
    req = req[req <= tr.timestamps.max()]          # frames after --max-frames were not input
    if len(req) <= len(tr):
        return tr, 0
    full, _ = tr.interpolate(req, max_gap=np.inf, max_dt=np.inf)
    return full, len(full) - len(tr)

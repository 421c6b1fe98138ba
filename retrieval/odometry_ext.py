"""``kartvo odometry SOURCE --map MAPDIR -o OUT.txt``: a metric trajectory in the map's frame.

After the VO has run, each keyframe is retrieved in the map (its own SIFT descriptors turned
into RootSIFT, or features extracted afresh in ORB/KLT mode) and verified geometrically; the
verified positions fix scale and position by a robust sliding-window similarity
(retrieval.scale). Writes next to ``-o``: ``<stem>.scale.json`` (scale and its uncertainty over
time) and ``<stem>.scale.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from retrieval import RetrievalError

log = logging.getLogger(__name__)


def keyframe_queries(snapshot: Any, source: Any, features: str, n_features: int
                     ) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(trajectory row, undistorted xy, descriptors comparable with the map) per keyframe."""
    from vo.features import rootsift

    out = []
    need_extract = []
    for kf in snapshot.keyframes:
        d = kf.desc
        if d is not None and d.dtype != np.uint8 and d.shape[1] == 128:
            # the VO's SIFT descriptors: RootSIFT is a fixed function of them
            if features == "rootsift" and not _is_rootsift(d):
                d = rootsift(d)
            out.append((int(kf.frame), np.asarray(kf.xy, np.float64), d.astype(np.float32)))
        else:
            need_extract.append(int(kf.frame))
    if need_extract:
        from vo.features import FeatureExtractor

        fx = FeatureExtractor(features, n_features=n_features)
        want = set(need_extract)
        for row, fr in enumerate(source):
            if row in want:
                f = fx.extract(fr.image)
                out.append((row, fr.camera.undistort_points(f.xy), f.descriptors))
    return sorted(out, key=lambda q: q[0])


def _is_rootsift(d: np.ndarray) -> bool:
    # RootSIFT rows have unit L2 norm (square roots of an L1-normalised vector)
    return bool(np.allclose(np.linalg.norm(d[:20], axis=1), 1.0, atol=1e-3))


class MapScaleExtension:
    """``--map MAPDIR`` for ``kartvo odometry`` (entry point ``10-map``)."""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("metric scale from a geo-tagged map (retrieval)")
        g.add_argument("--map", metavar="MAPDIR", help="geo-tagged map (kartvo map build): "
                       "write a metric trajectory in the map's frame")
        g.add_argument("--map-window", type=int, default=40, metavar="N",
                       help="verified retrievals per sliding-window scale fit (default 40)")

    def wants(self, args: argparse.Namespace) -> bool:
        return getattr(args, "map", None) is not None

    def check(self, args: argparse.Namespace) -> None:
        from retrieval.mapfile import load_map

        if args.map_window < 5:
            raise RetrievalError(f"--map-window must be at least 5, got {args.map_window}")
        self.gm = load_map(args.map)     # refuses a corrupt, tampered or old map before the VO
        from vo.fileio import check_output_file, check_plot_file, json_with

        out = Path(args.out)             # the two files written next to -o, checked before too
        check_output_file(out.with_suffix(".scale.json"), "-o", inputs=[args.source, args.map],
                          overwrite=args.overwrite, kind="scale report",
                          replaceable=json_with(format="kartvo-map-scale/1"))
        check_plot_file(out.with_suffix(".scale.png"), "-o", inputs=[args.source, args.map],
                        overwrite=args.overwrite)

    def check_source(self, args: argparse.Namespace, source: Any) -> None:
        """A map from images of another size cannot localise these frames: say so before
        the VO runs (the localiser would refuse only after it)."""
        cam, mc = source.camera, self.gm.camera
        if cam.width and mc.width and (cam.width, cam.height) != (mc.width, mc.height):
            raise RetrievalError(f"images are {cam.width}x{cam.height}, but the map {args.map} "
                                 f"was built from {mc.width}x{mc.height} images (another camera "
                                 "or resolution)", args.source)

    def configure(self, args: argparse.Namespace, cfg: Any) -> Any:
        return cfg

    def apply(self, run: Any) -> Any:
        from retrieval.localise import MapLocaliser
        from retrieval.scale import apply_track, windowed_similarity
        from vo.commands.odometry import replace_trajectory
        from vo.fileio import atomic_write_json
        from vo.trajectory import Trajectory

        args, res = run.args, run.result
        snap = getattr(res, "map", None)
        if snap is None:
            raise RetrievalError("the VO run kept no keyframes; --map needs them")
        gm = self.gm
        cam = snap.camera
        loc = MapLocaliser(gm, cam)
        qs = keyframe_queries(snap, run.source, gm.config.features, gm.config.n_features)
        poses = run.trajectory.poses
        rows, pos, w, n_q, kept = [], [], [], 0, []
        from vo.cliutil import progress

        for row, xy, desc in progress(qs, total=len(qs), desc="map retrieval",
                                      unit="keyframe"):
            n_q += 1
            if row >= len(poses):
                continue
            r = loc.query(xy, desc, k=5)
            kept.append({"row": int(row), "frame": int(run.frame_ids[row]) if row < len(
                run.frame_ids) else int(row), "map_frames": [c.map_frame for c in r.candidates],
                "inliers": [c.inliers for c in r.candidates],
                "position": None if r.position is None else [float(v) for v in r.position]})
            if r.position is not None:
                rows.append(row)
                pos.append(r.position)
                w.append(r.best.inliers)
        rows_a = np.asarray(rows, dtype=np.int64)
        # with a camera height the VO is metric already: the map then fixes only the pose
        # (SE(3) windows, scale 1) and the free-scale fit is reported as a cross-check
        fixed = 1.0 if getattr(run.config, "camera_height", None) is not None else None
        out = Path(args.out)
        js = out.with_suffix(".scale.json")
        try:
            track = windowed_similarity(rows_a, poses[rows_a, :3, 3],
                                        np.asarray(pos).reshape(-1, 3),
                                        np.sqrt(np.asarray(w, dtype=np.float64)), len(poses),
                                        window=args.map_window, fixed_scale=fixed)
        except RetrievalError as e:
            # the VO's own trajectory is still written; say why it is not metric
            atomic_write_json(js, {"format": "kartvo-map-scale/1", "map": str(args.map),
                                   "keyframes_queried": n_q, "verified": len(rows),
                                   "window": args.map_window, "error": e.message,
                                   "windows": [], "retrievals": kept})
            return replace_trajectory(run, run.trajectory, f"map {args.map}: {len(rows)} of "
                                      f"{n_q} keyframes verified; NO metric scale: {e.message}"
                                      "; the trajectory written is the VO's own",
                                      **{"retrievals": str(js)})
        metric = apply_track(poses, track)
        tr = Trajectory(run.trajectory.timestamps, metric)
        ts = run.trajectory.timestamps
        series = [{"row": int(r), "frame": int(run.frame_ids[r]) if r < len(run.frame_ids)
                   else int(r), "timestamp": float(ts[r]), "scale": f.s,
                   "scale_sigma": None if not np.isfinite(f.sigma_s) else f.sigma_s,
                   "retrievals": f.n, "inliers": f.n_inliers, "rms_m": f.rms_m}
                  for r, f in zip(track.rows, track.fits, strict=True)]
        s_all = np.array([f.s for f in track.fits])
        atomic_write_json(js, {"format": "kartvo-map-scale/1", "map": str(args.map),
                               "keyframes_queried": n_q, "verified": len(rows),
                               "window": args.map_window, "median_scale": float(
                                   np.median(s_all)), "windows": series,
                               "retrievals": kept})
        png = out.with_suffix(".scale.png")
        plot_scale(png, series, tr, gm.position, f"{Path(args.source).name} on "
                   f"{Path(args.map).name}")
        lines = [f"map {args.map}: {len(rows)} of {n_q} keyframes verified; scale "
                 f"{np.median(s_all):.4g} m per VO unit (windows {s_all.min():.4g}-"
                 f"{s_all.max():.4g}); metric trajectory in the map's frame"]
        if fixed is not None:
            free = windowed_similarity(rows_a, poses[rows_a, :3, 3], np.asarray(pos),
                                       np.sqrt(np.asarray(w, dtype=np.float64)), len(poses),
                                       window=args.map_window)
            lines.append("scale from the camera height (kept); the map alone gives "
                         f"{np.median([f.s for f in free.fits]):.4g} x it")
        gt = getattr(run.source, "groundtruth", None)
        if gt is not None and len(gt) == len(tr):
            from vo.evaluate import ate

            e = ate(gt, tr, "se3")
            raw = float(np.sqrt(np.mean(np.sum((gt.poses[:, :3, 3] - metric[:, :3, 3]) ** 2,
                                                axis=1))))
            lines.append(f"metric trajectory vs ground truth: ATE SE(3) {e.rmse:.3f} m "
                         f"({100 * e.rmse / max(gt.path_length(), 1e-9):.2f} % of "
                         f"{gt.path_length():.1f} m), no alignment {raw:.3f} m")
        fixes, sigma = map_fixes(rows_a, np.asarray(pos).reshape(-1, 3), metric)
        lines.append(f"map positions kept for later stages: {len(fixes.rows)} of {len(rows)} "
                     f"(sigma {sigma:.3f} m from their residuals)")
        out_run = replace_trajectory(run, tr, *lines, **{"scale over time": str(js),
                                                         "scale plot": str(png)})
        return dataclasses.replace(out_run, fixes=fixes)


def map_fixes(rows: np.ndarray, pos: np.ndarray, metric: np.ndarray) -> tuple[Any, float]:
    """The verified map positions as :class:`vo.commands.odometry.PositionFixes` with one
    sigma for all: the median distance between each position and the metric trajectory's (a
    robust spread of the retrieval positions about the windowed fit; for isotropic errors it
    is 1.2-1.5 x their per-axis sigma, so on the safe side), at least ``MIN_FIX_SIGMA_M``.
    Positions farther than 3 sigma from the fit (a wrong retrieval it outvoted) are left out.
    Returns (fixes, sigma)."""
    from vo.commands.odometry import PositionFixes

    d = np.linalg.norm(pos - metric[rows, :3, 3], axis=1) if len(rows) else np.zeros(0)
    sigma = max(MIN_FIX_SIGMA_M, float(np.median(d))) if len(d) else MIN_FIX_SIGMA_M
    keep = d <= 3.0 * sigma
    return PositionFixes(rows=rows[keep], xyz=pos[keep],
                         sigma=np.full(int(keep.sum()), sigma)), sigma


MIN_FIX_SIGMA_M = 0.05   # a floor for the fixes' sigma: the map's geotags are no better than
#                          a few cm (the rendered ones are exact; a GNSS-tagged map's are worse)


def plot_scale(path: Path, series: list[dict], tr: Any, map_pos: np.ndarray, title: str
               ) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vo.fileio import _atomic

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    t = np.array([s["timestamp"] for s in series])
    s = np.array([s["scale"] for s in series])
    sg = np.array([np.nan if x["scale_sigma"] is None else x["scale_sigma"] for x in series])
    a.plot(t, s, "b-", lw=1.2, label="scale (window fit)")
    a.fill_between(t, s - sg, s + sg, color="b", alpha=0.2, label="±1 sigma (bootstrap)")
    a.set_xlabel("time (s)")
    a.set_ylabel("metres per VO unit")
    a.set_title("scale over time")
    a.legend(fontsize=8)
    P = tr.poses[:, :3, 3]
    b.plot(map_pos[:, 0], map_pos[:, 1], ".", ms=2, color="0.6", label="map frames")
    b.plot(P[:, 0], P[:, 1], "r-", lw=1, label="metric VO")
    b.set_aspect("equal")
    b.set_xlabel("x (m)")
    b.set_ylabel("y (m)")
    b.legend(fontsize=8)
    b.set_title("trajectory in the map's frame")
    fig.suptitle(title)
    fig.tight_layout()
    _atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
    return Path(path)

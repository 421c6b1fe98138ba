"""``kartvo lane detect | eval | steer``: lane-boundary detection, its evaluation, and the steer
derived over a recording against the recorded manual and the ideal steer."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

import numpy as np

from lanefollow import LaneError
from lanefollow.config import LaneConfig, preset_names
from lanefollow.evaluate import DEFAULT_THRESHOLD_PX, evaluate, ideal_steer
from lanefollow.files import (
    IMAGE_EXT,
    VIDEO_EXT,
    Annotator,
    detections_json,
    entry,
    is_recording,
    iter_items,
    open_frames,
    read_labels,
    read_lateral,
    source_fps,
    write_json,
)
from vo.cliutil import (
    add_config_options,
    add_overwrite_option,
    apply_common,
    config_from_args,
    make_parser,
    progress,
)
from vo.fileio import (
    atomic_write_text,
    check_output_dir,
    check_output_file,
    check_plot_file,
    json_with,
    starts_with,
)

log = logging.getLogger("lanefollow")

USAGE = """usage: kartvo lane {detect,eval,steer} ...

  detect SOURCE -o detections.json   lane boundaries of every image (kartvo-lane-labels/1 JSON)
  eval LABELS DETECTIONS             confusion matrix, precision/recall/F1, MAPD per side
  steer SOURCE                       derived steer over a recording vs manual and ideal steer

Run 'kartvo lane COMMAND --help' for a command's options."""


def _config_args(p: argparse.ArgumentParser) -> None:
    # --preset, --config FILE.toml, --set [lane.]key=value: the project-wide scheme (vo.settings)
    add_config_options(p, "lane", presets=True, default_preset="auto",
                       preset_names=preset_names())


def _source_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="a frame source (folder of images, kart recording, tub, "
                   "dataset folder), a labels file, one image or a video")
    p.add_argument("--calib", help="calibration file for the source (a plain image folder "
                   "without one gets a nominal camera of the preset's hfov_deg)")
    p.add_argument("--source-type", help="force the source type (see vo.sources.SOURCE_TYPES)")
    p.add_argument("--max-frames", type=int, default=None)


def _items(args: argparse.Namespace, cfg: LaneConfig, cam: str = "centre"):
    if args.source_type is not None:
        from vo.sources import SOURCE_TYPES

        if args.source_type not in SOURCE_TYPES:
            raise LaneError(f"unknown --source-type {args.source_type!r}; known: "
                            f"{', '.join(SOURCE_TYPES)}")
    return iter_items(args.source, cam, args.max_frames, calib=args.calib,
                      source_type=args.source_type, hfov_deg=cfg.hfov_deg)


def _inputs(args: argparse.Namespace) -> list:
    preset = getattr(args, "preset", None)  # a name, or a file
    return [args.source, getattr(args, "calib", None),
            preset if preset and Path(preset).is_file() else None,
            *(getattr(args, "config", None) or [])]


def _is_detections(p: Path) -> bool:
    """An earlier `kartvo lane detect` output (safe to replace), not a user's labels file."""
    import json

    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(d, dict) and str(d.get("detector", "")).startswith("kartvo lane detect")


def _config(args: argparse.Namespace) -> LaneConfig:
    return config_from_args(args, "lane")


def cmd_detect(argv: list[str]) -> int:
    from lanefollow.boundaries import LaneDetector

    p = make_parser("lane detect", "Detect the ego lane's boundaries in every image of SOURCE "
                    "(a frame source, a labels file's images, one image or a video).")
    _source_args(p)
    _config_args(p)
    p.add_argument("-o", "--out", required=True, help="detections JSON")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing -o file that is not an earlier detections file")
    p.add_argument("--annotate", help="overlay images: a folder, or a video (.mp4/.avi) at the "
                   "source's frame rate")
    p.add_argument("--cam", default="centre", help="camera of a kart recording (default centre)")
    args = p.parse_args(argv)
    apply_common(args)
    check_output_file(args.out, "-o", inputs=_inputs(args), overwrite=args.overwrite,
                      replaceable=_is_detections, kind="detections file")
    if args.annotate and Path(args.annotate).suffix.lower() in VIDEO_EXT:
        check_output_file(args.annotate, "--annotate", inputs=_inputs(args),
                          overwrite=args.overwrite, kind="video")
    elif args.annotate:
        check_output_dir(args.annotate, "--annotate", inputs=_inputs(args))
    cfg = _config(args)
    items, total, src = _items(args, cfg, args.cam)
    # a video or a recording is a sequence: the previous frame's lines help the next one
    sequence = Path(args.source).suffix.lower() not in (".json",) and not (
        Path(args.source).is_file() and Path(args.source).suffix.lower() in IMAGE_EXT)
    det = LaneDetector(cfg)
    prev = None
    ann = Annotator(args.annotate, source_fps(args.source, src)) if args.annotate else None
    out = []
    n_found = [0, 0, 0]
    try:
        for it in progress(items, total, "detect"):
            b = det.detect(it.image, prev if sequence else None)
            prev = b if b.count else None
            n_found[b.count] += 1
            out.append(entry(it.key, it.image, b))
            if ann is not None:
                ann.add(it.key, it.image, b)
    finally:
        if ann is not None:
            ann.close()
    write_json(args.out, detections_json(out, str(args.preset)))
    print(f"{len(out)} images: both boundaries {n_found[2]}, one {n_found[1]}, none "
          f"{n_found[0]} -> {args.out}")
    return 0


def cmd_eval(argv: list[str]) -> int:
    p = make_parser("lane eval", "Score detections against lane labels: image-level confusion "
                    "matrix, precision, recall, F1 and MAPD per side.")
    p.add_argument("labels")
    p.add_argument("detections")
    p.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD_PX,
                   help=f"MAPD (px) up to which a detected line is correct (default "
                        f"{DEFAULT_THRESHOLD_PX:g})")
    p.add_argument("--json", help="also write the summary and per-image cells here")
    add_overwrite_option(p)
    args = p.parse_args(argv)
    apply_common(args)
    if not (math.isfinite(args.threshold) and args.threshold > 0):
        raise LaneError(f"--threshold must be a positive number of pixels, got {args.threshold}")
    if args.json:
        check_output_file(args.json, "--json", inputs=[args.labels, args.detections],
                          overwrite=args.overwrite, replaceable=json_with("summary", "images"),
                          kind="scores file")
    labels, _ = read_labels(args.labels)
    dets_list, _ = read_labels(args.detections)
    dets = {d["file"]: d for d in dets_list}
    missing = [e["file"] for e in labels if e["file"] not in dets]
    if len(missing) == len(labels) and labels:
        # detections of a differently rooted source: match by file name
        by_name = {Path(k).name: v for k, v in dets.items()}
        dets = {e["file"]: by_name[Path(e["file"]).name] for e in labels
                if Path(e["file"]).name in by_name}
        missing = [e["file"] for e in labels if e["file"] not in dets]
    if missing:
        log.warning("%d labelled images have no detection entry (counted as nothing detected), "
                    "e.g. %s", len(missing), missing[0])
    res = evaluate(labels, dets, args.threshold)
    print(res.table())
    if args.json:
        write_json(args.json, {"summary": res.summary(), "images": res.per_image})
    return 0


def _rolling(x: np.ndarray, n: int) -> np.ndarray:
    if len(x) < n or n <= 1:
        return x
    k = np.ones(n) / n
    xf = np.where(np.isfinite(x), x, 0.0)
    cnt = np.convolve(np.isfinite(x).astype(float), k, "same")
    with np.errstate(all="ignore"):
        return np.convolve(xf, k, "same") / cnt


def steer_series(source: str | Path, cfg: LaneConfig, max_frames: int | None = None,
                 sides: bool = True, manual_sign: float = 1.0,
                 detections: dict[str, dict] | None = None, calib: str | Path | None = None,
                 source_type: str | None = None) -> dict[str, np.ndarray]:
    """Per frame: derived (fused) steer, centre-only steer, boundary count, decision source, and
    the manual steer (``.controls``) and ideal steer (lateral.csv) where the recording has
    them. ``detections``, when given, receives each frame's detection (file -> entry)."""
    from lanefollow.pipeline import LanePipeline

    path = Path(source)
    items, total, src = iter_items(path, "centre", max_frames, calib=calib,
                                   source_type=source_type, hfov_deg=cfg.hfov_deg)
    side_src = {}
    if sides and is_recording(path):
        for cam in ("left", "right"):
            if (path / cam / "images").is_dir():
                side_src[cam] = open_frames(path, cam)
    camera = getattr(src, "camera", None) if is_recording(path) else None
    pipe = LanePipeline(cfg, camera=camera)
    its = {k: iter(v) for k, v in side_src.items()}
    derived, centre, count, index, source_code = [], [], [], [], []
    codes = {"centre": 0, "offtrack-left": 1, "offtrack-right": 2, "hold": 3, "stop": 4}
    for it in progress(items, total, "steer"):
        side_imgs = {c: next(i, None) for c, i in its.items()}
        imgs = [None if side_imgs.get(c) is None else side_imgs[c].image
                for c in ("left", "right")]
        d = pipe.decide(it.image, imgs[0], imgs[1], sides=bool(side_imgs))
        if detections is not None:
            detections[it.key] = d.detected.to_json()
        derived.append(d.command.steer)
        centre.append(math.nan if d.centre_steer is None else d.centre_steer)
        count.append(d.detected.count)
        index.append(it.index)
        source_code.append(codes.get(d.command.source, 5))
    out = {"index": np.array(index, dtype=int), "derived": np.array(derived),
           "centre": np.array(centre), "boundaries": np.array(count, dtype=int),
           "source": np.array(source_code, dtype=int)}
    controls = getattr(src, "controls", None)
    if controls is not None and "steer" in controls:
        out["manual"] = manual_sign * np.asarray(controls["steer"], dtype=float)[: len(index)]
    lat = read_lateral(path) if is_recording(path) else None
    if lat is not None and "curvature_1pm" in lat and len(index):
        idx = np.clip(out["index"], 0, len(lat["curvature_1pm"]) - 1)
        out["ideal"] = ideal_steer(lat["curvature_1pm"][idx], cfg.wheelbase_cm / 100.0,
                                   cfg.max_wheel_angle_deg)
        if "lateral_offset_cm" in lat:
            out["lateral_offset_cm"] = lat["lateral_offset_cm"][idx]
    return out


def agreement(derived: np.ndarray, manual: np.ndarray, clear: float = 0.3) -> tuple[float, float]:
    """(sign agreement where |manual| >= clear, Pearson correlation) over finite pairs."""
    ok = np.isfinite(derived) & np.isfinite(manual)
    d, m = derived[ok], manual[ok]
    sel = np.abs(m) >= clear
    agree = float(np.mean(np.sign(d[sel]) == np.sign(m[sel]))) if sel.any() else math.nan
    corr = float(np.corrcoef(d, m)[0, 1]) if d.size > 2 and d.std() > 0 and m.std() > 0 \
        else math.nan
    return agree, corr


# A correlation below this between the derived and the logged manual steer says the log's sign
# convention is the other one. Measured: the donkeycar tub in ../shared/data (positive = left),
# preset tape, 1078 frames: r = -0.632 (sign agreement 0.013) with --manual-sign 1, +0.632
# (0.987) with -1; its first 40 frames -0.738 / +0.738. A rendered recording, whose log has our
# convention (lanefollow-eval-cw-zigzag-default, 150 frames, preset kart): +0.807. The detector
# is deterministic: the 40-frame figure was the same on 3 runs.
FLIPPED_SIGN_CORR = -0.2


def sign_hint(corr: float, manual_sign: float) -> str:
    """A warning when the derived steer correlates negatively with the logged manual steer."""
    if not (math.isfinite(corr) and corr < FLIPPED_SIGN_CORR):
        return ""
    other = -1 if manual_sign > 0 else 1
    return (f"the derived steer correlates negatively with the logged manual steer "
            f"(r = {corr:.2f}): the log's sign convention looks flipped (kartvo uses positive = "
            f"right); pass --manual-sign {other} if the log uses positive = "
            f"{'left' if manual_sign > 0 else 'right'}")


STEER_CSV_HEAD = "index,derived,"  # how a --csv table of `lane steer` begins (steer_series)


def plot_steer(series: dict[str, np.ndarray], out: str | Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(series["derived"]))
    fig, ax = plt.subplots(figsize=(11, 3.6))
    ax.plot(x, series["derived"], lw=0.7, alpha=0.5, color="tab:blue", label="derived steer")
    ax.plot(x, _rolling(series["derived"], 9), lw=1.6, color="tab:blue",
            label="derived (rolling mean 9)")
    if "manual" in series:
        ax.plot(x, series["manual"], lw=0.8, color="tab:orange", alpha=0.8,
                label="recorded manual steer")
    if "ideal" in series:
        ax.plot(x, series["ideal"], lw=1.6, color="k", ls="--", label="ideal (bicycle model)")
    bad = series["boundaries"] == 0
    if bad.any():
        ax.plot(x[bad], series["derived"][bad], "r.", ms=3, label="no boundary detected")
    ax.set_xlabel("frame")
    ax.set_ylabel("steer (+ = right)")
    ax.set_ylim(-1.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def cmd_steer(argv: list[str]) -> int:
    p = make_parser("lane steer", "Derive the steer over a recording and compare it with the "
                    "recorded manual steer and (with ground truth) the ideal steer.")
    _source_args(p)
    _config_args(p)
    p.add_argument("--plot", help="figure (PNG) of derived vs manual vs ideal steer")
    p.add_argument("--csv", help="per-frame table")
    add_overwrite_option(p)
    p.add_argument("--no-sides", action="store_true", help="centre camera only")
    p.add_argument("--manual-sign", type=float, default=1.0, choices=(1.0, -1.0),
                   help="multiply the recorded steer by this (-1 for a car whose log uses "
                        "positive = left)")
    args = p.parse_args(argv)
    apply_common(args)
    if args.csv:
        check_output_file(args.csv, "--csv", inputs=_inputs(args), overwrite=args.overwrite,
                          replaceable=starts_with(STEER_CSV_HEAD), kind="steer table")
    if args.plot:
        check_plot_file(args.plot, "--plot", inputs=_inputs(args), overwrite=args.overwrite)
    cfg = _config(args)
    if args.source_type is not None:
        _items(args, cfg)  # validates the name
    s = steer_series(args.source, cfg, args.max_frames, not args.no_sides, args.manual_sign,
                     calib=args.calib, source_type=args.source_type)
    n = len(s["derived"])
    src_names = ["centre", "offtrack-left", "offtrack-right", "hold", "stop"]
    counts = ", ".join(f"{nm} {int((s['source'] == i).sum())}" for i, nm in enumerate(src_names)
                       if (s["source"] == i).any())
    print(f"{n} frames; decisions: {counts}; both boundaries in "
          f"{int((s['boundaries'] == 2).sum())}")
    if "manual" in s:
        a, c = agreement(s["derived"], s["manual"])
        print(f"vs manual steer: sign agreement {a:.3f} (|manual| >= 0.3), correlation {c:.3f}")
        hint = sign_hint(c, args.manual_sign)
        if hint:
            log.warning("%s", hint)
    if "ideal" in s:
        err = s["derived"] - s["ideal"]
        a, c = agreement(s["derived"], s["ideal"], 0.05)
        print(f"vs ideal steer: MAE {np.mean(np.abs(err)):.3f}, correlation {c:.3f}")
    if "lateral_offset_cm" in s:
        _, c = agreement(s["derived"], -s["lateral_offset_cm"], 5.0)
        print(f"vs ground-truth lateral offset: correlation of the steer with -offset {c:.3f} "
              f"(positive = it steers back towards the lane centre)")
    if args.csv:
        keys = list(s)
        lines = [",".join(keys)] + [",".join(f"{s[k][i]:.5g}" for k in keys) for i in range(n)]
        atomic_write_text(args.csv, "\n".join(lines) + "\n")
    if args.plot:
        plot_steer(s, args.plot, f"{args.source} (preset {args.preset})")
        print(f"plot -> {args.plot}")
    return 0


COMMANDS = {"detect": cmd_detect, "eval": cmd_eval, "steer": cmd_steer}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        raise LaneError(f"unknown lane command {name!r} (expected detect, eval or steer)")
    return COMMANDS[name](rest)

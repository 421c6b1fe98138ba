"""``kartvo sim``: the synthetic kart world.

``kartvo sim render --track utrack --laps 2 -o DIR`` writes a kart recording with ground truth
(layout in notes/CONTRACTS.md); ``kartvo sim tracks`` lists the tracks.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

from vo.cliutil import apply_common, make_parser
from vo.errors import VOError

log = logging.getLogger(__name__)

MIN_RENDER_SIDE = 32  # px: the smallest image the lane and VO code can do anything with
# Upper bounds, so a typo ends in one line instead of running out of memory after minutes:
MAX_RENDER_SIDE = 8192   # px (8K; the kart cameras are 848x480)
MAX_LAPS = 1000.0        # a 100 m lap at 2 m/s and 30 fps: 1.5 M frames
MAX_FPS = 1000.0
MAX_SPEED = 50.0         # m/s (180 km/h; the kart drives 2 m/s)


def _render(argv: list[str]) -> int:
    from vo.sim.nuisances import PRESETS as NZ
    from vo.sim.rig import PRESETS as RIGS
    from vo.sim.track import track_names

    p = make_parser("sim render", "Render a synthetic kart recording with ground truth. "
                    "Re-running into an interrupted folder with the same settings resumes it.")
    p.add_argument("--track", default="utrack", help=f"track name ({', '.join(track_names())}) "
                   "or a track JSON file (default utrack), or indoor:STYLE[:SEED] for an indoor "
                   "tape circuit seen by a small RC car's 160x120 cameras (STYLE: white_granite, "
                   "blue_tape, green_tape, red_tape, yellow_tape, dark_tape, road_mat; SEED "
                   "defaults to --seed)")
    p.add_argument("--laps", type=float, default=1.0, help="laps to drive (default 1)")
    p.add_argument("--direction", choices=("ccw", "cw"), default="ccw",
                   help="ccw = the track file's direction (default), cw = reversed")
    p.add_argument("--seed", type=int, default=1, help="world and nuisance seed (default 1)")
    p.add_argument("-o", "--out", required=True, help="recording folder to write")
    p.add_argument("--profile", choices=("centred", "edge", "zigzag"), default="centred",
                   help="lateral profile in the ego lane (default centred)")
    p.add_argument("--preset", choices=tuple(RIGS), default="kart",
                   help="camera rig: kart (1:8, camera 19 cm) or gokart (60 cm)")
    p.add_argument("--cameras", default="centre,left,right",
                   help="comma-separated cameras (default centre,left,right)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--speed", type=float, default=None,
                   help="kart speed m/s (default 2.0; indoor 1.0)")
    p.add_argument("--nuisances", choices=tuple(NZ), default="default",
                   help="nuisance preset (default: mild shadows, noise, vibration ...)")
    p.add_argument("--width", type=int, help="centre image width (all cameras scale with it)")
    p.add_argument("--height", type=int, help="centre image height")
    p.add_argument("--rig", metavar="JSON",
                   help="custom cameras: {name: {fx, fy, cx, cy, width, height, x, y, z, "
                        "yaw_deg, pitch_deg, roll_deg}} (mount in the kart body frame, metres, "
                        "degrees, pitch positive = down); replaces --preset/--cameras")
    p.add_argument("--frames", type=int, help="stop after this many frames")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a recording with other settings in the folder")
    args = p.parse_args(argv)
    apply_common(args)
    from vo.sim.indoor_live import is_indoor, parse_indoor

    indoor = is_indoor(args.track)
    if args.speed is None:
        args.speed = 1.0 if indoor else 2.0
    if indoor:
        parse_indoor(args.track, args.seed)   # a bad style or seed: one line naming it
    if args.frames is not None and args.frames <= 0:
        raise VOError(f"--frames must be positive, got {args.frames}")
    for opt, what, top in (("laps", "lap count", MAX_LAPS), ("fps", "fps", MAX_FPS),
                           ("speed", "speed", MAX_SPEED)):
        v = getattr(args, opt)
        if not (math.isfinite(v) and v > 0):
            raise VOError(f"--{opt}: {what} must be positive, got {v:g}")
        if v > top:
            raise VOError(f"--{opt}: {what} {v:g} is beyond what a render can hold (at most "
                          f"{top:g})")
    for opt in ("width", "height"):
        v = getattr(args, opt)
        if v is not None and v > MAX_RENDER_SIDE:
            raise VOError(f"--{opt} {v}: image size too large (at most {MAX_RENDER_SIDE} px)")
    small = [o for o in ("width", "height")
             if getattr(args, o) is not None and getattr(args, o) < MIN_RENDER_SIDE]
    if small:
        asked = f"{args.width or 'default'}x{args.height or 'default'}"
        raise VOError(f"--{small[0]} {getattr(args, small[0])}: image size {asked} too small; a "
                      f"render needs at least {MIN_RENDER_SIDE} px a side")
    if (args.width is None) != (args.height is None):
        log.info("only one of --width/--height given: the other keeps the camera's aspect")
    from vo.fileio import check_output_dir

    out_dir = check_output_dir(args.out, "-o")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / "recording.json").exists() \
            and not args.overwrite:  # (write_recording checks this too, after the slow set-up)
        raise VOError("output folder exists and is not a kart recording (use --overwrite)",
                      out_dir)
    if indoor:
        return _render_indoor(args)
    from vo.sim.record import write_recording
    from vo.sim.rig import load_rig
    from vo.sim.scene import make_scene

    rig = load_rig(args.rig) if args.rig else None
    t0 = time.perf_counter()
    scene = make_scene(track=args.track, laps=args.laps, seed=args.seed,
                       direction=args.direction, profile=args.profile, preset=args.preset,
                       cameras=args.cameras, fps=args.fps, speed=args.speed,
                       nuisances=args.nuisances, width=args.width, height=args.height,
                       max_frames=args.frames, rig=rig)
    out = write_recording(scene, Path(args.out), overwrite=args.overwrite,
                          show_progress=not args.quiet)
    if not args.quiet:
        print(f"kartvo sim: {len(scene.drive)} frames x {len(scene.rig)} cameras of "
              f"{scene.track.name} ({scene.drive.path_len:.1f} m lap) in "
              f"{time.perf_counter() - t0:.1f} s -> {out}")
    return 0


def _render_indoor(args) -> int:
    from vo.sim.indoor_record import check_indoor_options, write_indoor_recording

    check_indoor_options(args.profile, args.preset, args.rig)
    cams = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
    t0 = time.perf_counter()
    out = write_indoor_recording(args.out, args.track, seed=args.seed, laps=args.laps,
                                 direction=args.direction, fps=args.fps, speed=args.speed,
                                 nuisances=args.nuisances, cameras=cams, width=args.width,
                                 height=args.height, max_frames=args.frames,
                                 overwrite=args.overwrite, show_progress=not args.quiet)
    if not args.quiet:
        import json

        meta = json.loads((Path(out) / "recording.json").read_text(encoding="utf-8"))
        print(f"kartvo sim: {meta['frames']} frames x {len(meta['cameras'])} cameras of "
              f"{meta['track']} ({meta['lap_length_m']:.1f} m lap) in "
              f"{time.perf_counter() - t0:.1f} s -> {out}")
    return 0


def _tracks(argv: list[str]) -> int:
    from vo.sim.track import load_track, track_names

    p = make_parser("sim tracks", "List the synthetic tracks.")
    apply_common(p.parse_args(argv))
    for name in track_names():
        t = load_track(name)
        print(f"{name:10s} {t.length:7.1f} m centre line, {t.lanes} lanes, ego lane {t.ego_lane}: "
              f"{t.spec.get('description', '')}")
    return 0


def main(argv: list[str]) -> int:
    cmds = {"render": _render, "tracks": _tracks}
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: kartvo sim {render,tracks} [options]\n\n"
              "  render   render a synthetic kart recording with ground truth\n"
              "  tracks   list the tracks\n")
        return 0 if argv else 2
    if argv[0] not in cmds:
        raise VOError(f"unknown sim command {argv[0]!r} (expected render or tracks)")
    return cmds[argv[0]](argv[1:])

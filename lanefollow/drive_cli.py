"""``kartvo drive`` (the controller on the kart or in closed-loop simulation) and
``kartvo can monitor`` (bus traffic decoded with the DBC)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

from lanefollow import LaneError
from lanefollow.config import preset_names
from vo.cliutil import (
    add_config_options,
    add_overwrite_option,
    apply_common,
    config_from_args,
    make_parser,
)

log = logging.getLogger("lanefollow.drive")


def _parser() -> argparse.ArgumentParser:
    p = make_parser("drive", "Drive the kart with the lane follower: on the kart over CAN "
                    "(--can SPEC --cameras 0,1,2), or in closed-loop simulation (--sim).")
    p.add_argument("--sim", action="store_true", help="closed-loop simulation on a virtual bus")
    p.add_argument("--can", default=None, help="CAN bus spec: socketcan:can0, slcan:/dev/ttyACM0"
                   "@500000, pcan:PCAN_USBBUS1, virtual:NAME")
    p.add_argument("--cameras", default="0,1,2",
                   help="camera devices for centre,left,right (default 0,1,2; '-' skips one)")
    p.add_argument("--record", default=None, help="record images + CSV into this new folder")
    p.add_argument("--duration", type=float, default=None,
                   help="kart: stop after this many seconds (default: until q or Ctrl-C)")
    p.add_argument("--engage", action="store_true",
                   help="kart: engage as soon as the ECU and cameras are live (default: wait "
                        "for 'e' + Enter on the terminal)")
    g = p.add_argument_group("simulation")
    g.add_argument("--track", default="utrack",
                   help="a synthetic track (kartvo sim tracks), or indoor:STYLE[:SEED] for an "
                        "indoor tape circuit driven by a small RC car (STYLE: white_granite, "
                        "blue_tape, green_tape, red_tape, yellow_tape, dark_tape, road_mat; "
                        "SEED defaults to --seed)")
    g.add_argument("--laps", type=float, default=1.0)
    g.add_argument("--direction", choices=("ccw", "cw"), default="ccw")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--start-offset", type=float, default=0.0,
                   help="start offset from the lane centre in m (+ = right)")
    g.add_argument("--start-heading", type=float, default=0.0,
                   help="start heading error in degrees (+ = pointing right)")
    g.add_argument("--steer-method", choices=("intercept", "vanishing"), default=None,
                   help="default: intercept; on indoor tracks the lane settings' own (auto)")
    g.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault: stall:CAM@T, deadbus@T+D, heartbeat@T, estop@T, "
                        "perception@T, blind:CAM@T+D (repeatable)")
    g.add_argument("--width", type=int, default=None, help="centre camera width (default 848; "
                   "indoor 160)")
    g.add_argument("--height", type=int, default=None, help="centre camera height (default 480; "
                   "indoor 120)")
    g.add_argument("--fps", type=float, default=30.0)
    g.add_argument("--nuisances", default="default", help="none | default | harsh")
    g.add_argument("--report", default=None, help="report JSON (simulation)")
    g.add_argument("--plot", default=None, help="report plot PNG (simulation)")
    add_overwrite_option(p)
    # the project's settings scheme: --preset (lane), --config FILE.toml ([drive], [lane]),
    # --set drive.halt_brake=0.8 / --set lane.canny_low=60 (bare keys mean [drive]); the lane
    # preset's default depends on the track (kart, or auto indoors): drive_main fills it in
    add_config_options(p, "drive", presets=True, preset_names=preset_names(),
                       preset_note=" (lane settings; default kart, auto on indoor tracks)")
    return p


def drive_main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    apply_common(args)
    if not args.sim and args.can is None:
        raise LaneError("give --sim, or --can SPEC for the kart")
    for name in ("duration", "fps", "laps"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise LaneError(f"--{name} must be a positive number, got {v:g}")
    from vo.sim.indoor_live import is_indoor, parse_indoor

    indoor = bool(args.sim) and is_indoor(args.track)
    if indoor:
        parse_indoor(args.track, args.seed)   # a bad style or seed: one line naming it
    if args.preset is None:
        args.preset = "auto" if indoor else "kart"
    if args.steer_method is None and not indoor:
        args.steer_method = "intercept"
    dcfg = config_from_args(args, "drive")
    lcfg = config_from_args(args, "lane")
    if args.sim:
        return _sim(args, dcfg, lcfg)
    return _kart(args, dcfg, lcfg)


def _sim(args: argparse.Namespace, dcfg: Any, lcfg: Any) -> int:
    from lanefollow.closedloop import SimOptions, parse_fault, rig_cameras, run_closed_loop
    from lanefollow.record import Recorder, check_output_dir
    from lanefollow.simreport import plot_report
    from vo.fileio import check_output_file, check_plot_file, json_with

    report = plot = None
    if args.report:  # before the drive, not after it; never over a user's file
        report = check_output_file(args.report, "--report", overwrite=args.overwrite,
                                   replaceable=json_with("mae_deviation_cm", "steer_method"),
                                   kind="drive report")
    if args.plot:
        plot = check_plot_file(args.plot, "--plot", overwrite=args.overwrite)
    if args.record:
        check_output_dir(Path(args.record))
    from vo.sim.indoor_live import is_indoor

    indoor = is_indoor(args.track)
    if args.width is None:
        args.width = 160 if indoor else 848
    if args.height is None:
        args.height = 120 if indoor else 480
    if args.width < 64 or args.height < 48:
        raise LaneError(f"image size too small: {args.width}x{args.height}")
    faults = tuple(parse_fault(f) for f in args.fault)
    opts = SimOptions(track=args.track, laps=args.laps, direction=args.direction, seed=args.seed,
                      start_offset_m=args.start_offset, start_heading_deg=args.start_heading,
                      steer_method=args.steer_method, width=args.width, height=args.height,
                      nuisances=args.nuisances, fps=args.fps, faults=faults)
    if dcfg.rate_hz != args.fps:
        from dataclasses import replace

        dcfg = replace(dcfg, rate_hz=args.fps)  # the sender runs at the processing rate
    recorder = None
    if args.record:
        cams = {c.name: c.intrinsics_dict() for c in rig_cameras(opts)}
        recorder = Recorder(args.record, cams, args.fps, dcfg.record_queue, dcfg.record_flush_s,
                            meta={"simulated_drive": True, "track": args.track}).start()
    try:
        res = run_closed_loop(opts, dcfg, lcfg, show_progress=not args.quiet,
                              recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close()
    r = res.report
    if recorder is not None:
        r["recording"] = {"path": str(args.record), "ticks": recorder.written,
                          "dropped": recorder.dropped}
    if report is not None:
        from vo.fileio import atomic_write_json

        atomic_write_json(report, r)
    if plot is not None:
        plot_report(res, plot)
    keys = ("mae_deviation_cm", "max_deviation_cm", "off_track_events", "laps_completed",
            "lap_time_s", "dropped_ticks", "latency_ms_p50", "latency_ms_p99", "steer_method")
    print(" ".join(f"{k}={r[k]}" for k in keys))
    for tr in r["transitions"]:
        print(f"t={tr['t']:.3f} {tr['from']} -> {tr['to']}: {tr['cause']}")
    return 0


def _kart(args: argparse.Namespace, dcfg: Any, lcfg: Any) -> int:
    from lanefollow.can import CanLink, KartCodec, open_bus
    from lanefollow.controller import Controller, ThreadedLoop
    from lanefollow.parts import Grabber, opencv_camera
    from lanefollow.pipeline import LanePipeline
    from lanefollow.record import Recorder, check_output_dir
    from vo.camera import PinholeCamera

    if args.record:
        check_output_dir(Path(args.record))
    devs = [d.strip() for d in args.cameras.split(",")]
    if len(devs) != 3:
        raise LaneError(f"--cameras needs three devices (centre,left,right), got {args.cameras!r}")
    link = CanLink(open_bus(args.can), KartCodec())
    caps, grabbers = [], {}
    for name, dev in zip(("centre", "left", "right"), devs, strict=True):
        if dev == "-":
            continue
        cap, read = opencv_camera(dev, lcfg.width, lcfg.height, dcfg.rate_hz)
        caps.append(cap)
        grabbers[name] = Grabber(name, read, time.monotonic)
    if "centre" not in grabbers:
        raise LaneError("the centre camera is required")
    fx, fy, cx, cy = lcfg.intrinsics()
    cam = PinholeCamera(fx, fy, cx, cy, lcfg.width, lcfg.height)
    pipe = LanePipeline(lcfg, cam)
    recorder = None
    if args.record:
        recorder = Recorder(args.record, {n: cam for n in grabbers}, dcfg.rate_hz,
                            dcfg.record_queue, dcfg.record_flush_s,
                            meta={"can": args.can, "nominal_intrinsics": True}).start()
    ctl = Controller(pipe.decide, grabbers, link, dcfg, time.monotonic,
                     record=None if recorder is None else recorder.queue,
                     lane_width_cm=lcfg.lane_width_cm)
    ctl.keep_ticks = False
    loop = ThreadedLoop(ctl)

    def keys() -> None:
        print("kartvo drive: 'e' engage, 'd' disengage, 'r' reset after a halt, 'q' quit",
              file=sys.stderr)
        try:
            lines = iter(sys.stdin)
            for line in lines:
                if not _key(line):
                    return
        except (OSError, ValueError):  # no usable terminal (a service, a test): keys are off
            return

    def _key(line: str) -> bool:
        c = line.strip().lower()[:1]
        if c == "e":
            ctl.engage("operator engage (terminal)")
        elif c == "d":
            ctl.disengage("operator disengage (terminal)")
        elif c == "r":
            ctl.reset("operator reset (terminal)")
        elif c == "q":
            loop.stop()
            return False
        return True

    threading.Thread(target=keys, daemon=True).start()
    if args.engage:
        def auto() -> None:  # try for 10 s while the loop runs, then give up (logged)
            for _ in range(100):
                if loop.stopped or ctl.engage("operator engage (--engage)"):
                    return
                time.sleep(0.1)
        threading.Thread(target=auto, daemon=True).start()
    try:
        loop.run(args.duration)
    except KeyboardInterrupt:
        loop.stop()
    finally:
        if ctl.state == "engaged":
            ctl.halt("kartvo drive stopped")
        for c in caps:
            c.release()
        link.close()
        if recorder is not None:
            recorder.close()
    print(json.dumps({"ticks": loop.ticks, "dropped_ticks": loop.dropped_ticks,
                      "transitions": [t.__dict__ for t in ctl.transitions],
                      "can": link.stats.to_dict(),
                      "recorder_dropped": None if recorder is None else recorder.dropped}))
    return 0


def can_main(argv: list[str]) -> int:
    """``kartvo can monitor [--can SPEC] [--duration S] [--count N]``."""
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: kartvo can monitor [--can SPEC] [--duration S] [--count N]\n\n"
              "  monitor   decode and print the bus traffic with lanefollow/kart.dbc")
        return 0 if argv else 2
    if argv[0] != "monitor":
        raise LaneError(f"unknown can command {argv[0]!r} (expected monitor)")
    p = make_parser("can monitor", "Print every frame on the bus decoded with kart.dbc; "
                    "unknown and malformed frames are shown raw and counted.")
    p.add_argument("--can", default="socketcan:can0", help="bus spec (default socketcan:can0)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--count", type=int, default=None, help="stop after this many frames")
    args = p.parse_args(argv[1:])
    apply_common(args)
    from lanefollow.can import BusError, KartCodec, describe, open_bus

    bus = open_bus(args.can)
    codec = KartCodec()
    t0 = time.monotonic()
    n = 0
    try:
        while True:
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            if args.count is not None and n >= args.count:
                break
            try:
                msg = bus.recv(timeout=0.1)
            except Exception as e:  # noqa: BLE001 - any driver error is a bus error here
                raise BusError(f"CAN receive failed: {e.__class__.__name__}: {e}") from None
            if msg is None:
                continue
            n += 1
            t = time.monotonic() - t0
            if msg.is_error_frame:
                codec.stats.received += 1
                codec.stats.malformed += 1
                print(f"{t:9.3f} error frame")
                continue
            d = codec.decode(msg.arbitration_id, bytes(msg.data))
            if d is None:
                print(f"{t:9.3f} 0x{msg.arbitration_id:03X} ignored ({len(msg.data)} bytes "
                      f"{bytes(msg.data).hex()})")
            else:
                print(f"{t:9.3f} 0x{msg.arbitration_id:03X} {describe(*d)}")
            sys.stdout.flush()
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    s = codec.stats
    print(f"frames {s.received}: unknown {s.unknown}, malformed {s.malformed}, heartbeat "
          f"counter jumps {s.counter_jumps}")
    return 0

"""The ``kartvo`` command: a thin dispatcher over the ``kartvo.commands`` entry points.

Each package registers its own subcommands in ``pyproject.toml``; only the one that runs is
imported, so the bottom layer (``vo``) never imports the packages above it and ``kartvo --help``
stays fast. A subcommand is a callable ``main(argv: list[str]) -> int``.
"""

from __future__ import annotations

import logging
import os
import sys
from importlib.metadata import entry_points

from vo.errors import KartvoError

log = logging.getLogger("kartvo")

_SUMMARIES = {
    "odometry": "reconstruct a camera trajectory from a frame source (monocular VO)",
    "compare": "run every feature x matcher variant on a source; table + plot",
    "eval": "ATE / RPE / KITTI segment errors of an estimate against ground truth",
    "calibrate": "calibrate a camera from chessboard photos; writes OpenCV YAML",
    "sim": "render synthetic kart recordings with ground truth",
    "demo": "the main job: render a short recording and run every capability on it",
    "lane": "lane-boundary detection, evaluation and steering",
    "config": "print the effective settings of every package (--config, --set, --preset)",
    "map": "build a geo-tagged image map (VLAD + index) and query it",
    "optimise": "optimise a stored pose graph (g2o) with robust loop handling",
    "view": "show or render trajectories and landmarks (Open3D, or a PNG)",
    "drive": "the production controller: drive the kart over CAN, or in closed-loop simulation",
    "can": "CAN tools: decode and print bus traffic with the kart's DBC",
}


def _commands() -> dict:
    return {ep.name: ep for ep in entry_points(group="kartvo.commands")}


def _usage(cmds: dict) -> str:
    width = max((len(n) for n in cmds), default=8)
    lines = ["usage: kartvo [--version] COMMAND [ARGS...]", "", "commands:"]
    for name in sorted(cmds):
        lines.append(f"  {name:<{width}}  {_SUMMARIES.get(name, '')}".rstrip())
    lines += ["", "Run 'kartvo COMMAND --help' for a command's options."]
    return "\n".join(lines)


def run_guarded(fn, argv: list[str]) -> int:
    """Run a command, turning user errors into one line on stderr and a non-zero exit code."""
    try:
        rc = fn(argv)
        return 0 if rc is None else int(rc)
    except KartvoError as e:
        print(f"kartvo: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("kartvo: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except MemoryError:
        print("kartvo: error: out of memory", file=sys.stderr)
        return 3


def _quiet_native_logs(argv: list[str]) -> None:
    """OpenCV's and FFmpeg's own stderr lines (a file that is not a video, an image it cannot
    open) would come on top of the one-line error; unless --verbose, only errors we raise are
    shown. Set before cv2 is imported; the environment can still override them."""
    if "-v" in argv or "--verbose" in argv:
        return
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _quiet_native_logs(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cmds = _commands()
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage(cmds))
        return 0 if argv else 2
    if argv[0] == "--version":
        from importlib.metadata import version

        print(f"kartvo {version('kartvo')}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in cmds:
        print(f"kartvo: error: unknown command {name!r} (commands: {', '.join(sorted(cmds))}; "
              "see 'kartvo --help')", file=sys.stderr)
        return 2
    try:
        fn = cmds[name].load()
    except ImportError as e:      # a package or optional dependency missing from the install
        print(f"kartvo: error: the {name!r} command cannot load ({e}); reinstall with "
              "./setup.sh", file=sys.stderr)
        return 2
    return run_guarded(fn, rest)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

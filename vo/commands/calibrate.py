"""``kartvo calibrate IMAGES... --board 9x6 --square 0.025 -o camera.yaml``."""

from __future__ import annotations

import math
from pathlib import Path

from vo.cliutil import apply_common, make_parser
from vo.errors import VOError


def _written_by_calibrate(p: Path) -> bool:
    """An earlier output of this command (it records its RMS error), not a user's own file."""
    try:
        return "rms_reprojection_px" in p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False


def main(argv: list[str]) -> int:
    p = make_parser("calibrate", "Calibrate a camera from chessboard photos (OpenCV). Writes "
                    "OpenCV YAML that --camera options and vo.camera.load_camera read.")
    p.add_argument("images", nargs="+", help="image files and/or folders of images")
    p.add_argument("--board", default="9x6", help="inner corners per row x per column "
                   "(default 9x6)")
    p.add_argument("--square", type=float, default=1.0,
                   help="square size in your unit, e.g. 0.025 for 25 mm (default 1)")
    p.add_argument("-o", "--output", default="camera.yaml", help="output OpenCV YAML "
                   "(default camera.yaml); .json writes intrinsics.json instead")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output file that kartvo calibrate did not write")
    args = p.parse_args(argv)
    apply_common(args)

    from vo.calibrate import calibrate, parse_board
    from vo.camera import save_json, save_opencv_yaml
    from vo.fileio import check_output_file

    out = Path(args.output)
    board = parse_board(args.board)
    if not (math.isfinite(args.square) and args.square > 0):
        raise VOError(f"--square must be a positive size, got {args.square}")
    check_output_file(out, "-o", inputs=args.images, overwrite=args.overwrite,
                      replaceable=_written_by_calibrate, kind="calibration")
    res = calibrate(args.images, board, args.square)
    try:
        if out.suffix.lower() == ".json":
            save_json(res.camera, out, {"rms_reprojection_px": res.rms})
        else:
            save_opencv_yaml(res.camera, out, {"rms_reprojection_px": res.rms,
                                               "views_used": len(res.used)})
    except OSError as e:
        raise VOError(f"cannot write: {e.strerror or e}", out) from None
    c = res.camera
    print(f"boards detected: {len(res.used)} of {len(res.used) + len(res.skipped)}")
    for f, why in res.skipped.items():
        print(f"  skipped {f.name}: {why}")
    print(f"RMS reprojection error: {res.rms:.3f} px")
    print(f"fx={c.fx:.2f} fy={c.fy:.2f} cx={c.cx:.2f} cy={c.cy:.2f} size={c.width}x{c.height}")
    print("distortion: " + " ".join(f"{d:.5f}" for d in c.dist))
    print(f"wrote {out}")
    return 0

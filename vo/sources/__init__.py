"""Frame sources, auto-detected from a path (``open_source``), overridable by name.

Each reader module exposes ``detect(path) -> bool`` and ``open(path, camera=None, **kw)``.
Detection tries them in the order of ``SOURCE_TYPES``; the first that claims the path wins.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sources.base import Frame, FrameSource

# name -> module under vo.sources; order matters for auto-detection (most specific first).
SOURCE_TYPES: dict[str, str] = {
    "kartlog": "vo.sources.kartlog",      # kart recording (also what `kartvo sim render` writes)
    "donkeycar": "vo.sources.donkeycar",  # donkeycar tub v2 (catalogs + manifest.json)
    "kitti": "vo.sources.kitti",          # official KITTI odometry layout
    "tum": "vo.sources.tum",              # official TUM RGB-D layout (rgb.txt + groundtruth.txt)
    "euroc": "vo.sources.euroc",          # EuRoC / ASL folders (mav0/cam0/data.csv)
    "folder": "vo.sources.folder",        # images/NNNNNN.png + intrinsics.json (+ poses, times)
    "images": "vo.sources.images",        # a plain image folder + a calibration file
    "video": "vo.sources.video",          # a video file + a calibration file
    "synthetic": "vo.sources.synthetic",  # rendered on the fly: "synthetic:utrack"
}


# Readers whose ``camera=`` must be a PinholeCamera; the others also take a calibration file
# (sized from their images) or "nominal:<FOV>".
_CAMERA_OBJECT_ONLY = ("kartlog", "synthetic")


def _module(name: str):
    try:
        return importlib.import_module(SOURCE_TYPES[name])
    except KeyError:
        raise VOError(f"unknown source type {name!r}; known: {', '.join(SOURCE_TYPES)}") from None
    except ModuleNotFoundError as e:
        if e.name == SOURCE_TYPES[name]:
            raise VOError(f"source type {name!r} is not available in this build") from None
        raise


def detect_source_type(path: str | Path) -> str:
    """Name of the first reader that recognises ``path``."""
    s = str(path)
    if s.startswith("synthetic:"):
        return "synthetic"
    p = Path(path)
    if not p.exists():
        raise VOError("no such file or folder", p)
    for name in SOURCE_TYPES:
        if name == "synthetic":
            continue
        try:
            mod = _module(name)
        except VOError:
            continue
        try:
            claimed = mod.detect(p)
        except OSError:  # e.g. a folder we may not list: not this layout
            claimed = False
        if claimed:
            return name
    what = "this folder has no image files (png, jpg, ...) and no known dataset layout" \
        if p.is_dir() else "not a video, and no known frame source file"
    raise VOError(
        f"cannot tell what kind of frame source this is: {what} (see datasets/README.md for the "
        "layouts; force one with --source-type)",
        p,
    )


def open_source(path: str | Path, source_type: str | None = None,
                camera: PinholeCamera | str | Path | None = None, **kwargs) -> FrameSource:
    """Open ``path`` as a frame source of ``source_type`` (auto-detected when ``None``).

    ``camera`` overrides the source's calibration: a :class:`PinholeCamera`, a calibration
    file (see :func:`vo.camera.load_camera`), or ``"nominal:<horizontal FOV deg>"``. Common
    options of the image-file readers: ``max_frames``, ``stride``, ``indices``, ``grey``
    (see ``datasets/README.md``).

    ``frames``: a ``slice`` of frame positions to keep (``kartvo ... --frames START:STOP``);
    each frame keeps its index in the whole source.
    """
    name = source_type or detect_source_type(path)
    if name in _CAMERA_OBJECT_ONLY and isinstance(camera, str | Path):
        from vo.camera import load_camera

        camera = load_camera(camera)  # these readers take a PinholeCamera, not a file
    frames = kwargs.pop("frames", None)
    where = path if name == "synthetic" else Path(path)
    src = _module(name).open(where, camera=camera, **kwargs)
    if frames is None:
        return src
    if kwargs.get("indices") is not None or kwargs.get("max_frames") is not None:
        raise VOError("give either a frame range or indices/max_frames, not both", path)
    keep = np.arange(len(src))[frames]
    if len(keep) == 0:
        raise VOError(f"the frame range {_slice_text(frames)} selects no frame of its "
                      f"{len(src)}", path)
    if name in ("synthetic",):
        raise VOError("a frame range needs a recorded source (not the synthetic generator)",
                      path)
    return _module(name).open(where, camera=camera, indices=keep, **kwargs)


def _slice_text(s: slice) -> str:
    a = "" if s.start is None else str(s.start)
    b = "" if s.stop is None else str(s.stop)
    return f"{a}:{b}" + ("" if s.step in (None, 1) else f":{s.step}")


__all__ = ["Frame", "FrameSource", "SOURCE_TYPES", "detect_source_type", "open_source"]

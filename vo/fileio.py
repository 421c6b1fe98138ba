"""Atomic file writes: a temp file in the same folder, then rename (no half files on a crash)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


def _atomic(path: str | Path, write: Callable[[str], None], suffix: str = ".tmp") -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.stem}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def atomic_write_text(path: str | Path, text: str) -> Path:
    def w(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)

    return _atomic(path, w)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    return _atomic(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1) + "\n")


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` atomically; arrays must not be object arrays (no pickle)."""
    for k, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"array {k!r} has dtype object; it would need pickle")
    return _atomic(path, lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".npz")


def atomic_imwrite(path: str | Path, image: np.ndarray, params: list[int] | None = None) -> Path:
    """``cv2.imwrite`` atomically (the temp file keeps the extension so OpenCV picks the codec)."""
    import cv2

    ext = Path(path).suffix or ".png"

    def w(tmp: str) -> None:
        if not cv2.imwrite(tmp, image, params or []):
            raise OSError(f"cv2.imwrite failed for {path}")

    return _atomic(path, w, suffix=ext)


# ---- a user's text file, read with a one-line error -----------------------------------------

def _binary_kind(data: bytes, e: UnicodeDecodeError) -> str:
    head = data[:16]
    if head.startswith((b"\x89PNG", b"\xff\xd8", b"BM", b"GIF8", b"II*", b"MM\x00*")):
        return "an image"
    return "binary data, not UTF-8 text" if b"\x00" in head else f"not UTF-8 text at byte {e.start}"


def read_error(e: BaseException) -> str:
    """What went wrong reading a file, in words (for a one-line error)."""
    if isinstance(e, UnicodeDecodeError):
        return "not a text file (binary data, or not UTF-8)"
    if isinstance(e, IsADirectoryError):
        return "is a folder, expected a file"
    if isinstance(e, FileNotFoundError):
        return "file not found"
    if isinstance(e, OSError):
        return str(e.strerror or e)
    return f"{e.__class__.__name__}: {e}"[:120]


NOT_REGULAR = "is not a regular file (a pipe, socket or device)"  # reading it could block


def is_special_file(p: Path) -> bool:
    """True for a FIFO, socket or device: reading one may block forever, so readers refuse."""
    try:
        return p.exists() and not p.is_file() and not p.is_dir()
    except OSError:
        return False


def read_user_bytes(path: str | Path, kind: str, error: type[Exception] | None = None) -> bytes:
    """The bytes of a file the user gave, or one error naming it (missing, a folder, a pipe or
    device, unreadable); see :func:`read_user_text`."""
    from vo.errors import VOError

    err = error or VOError
    p = Path(path)
    if is_special_file(p):
        raise err(f"{NOT_REGULAR}, expected a {kind}", p)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise err(f"{kind} not found", p) from None
    except IsADirectoryError:
        raise err(f"is a folder, expected a {kind}", p) from None
    except OSError as e:
        raise err(f"cannot read the {kind}: {e.strerror or e.__class__.__name__}", p) from None


def read_user_text(path: str | Path, kind: str, error: type[Exception] | None = None,
                   expected: str = "") -> str:
    """The UTF-8 text of a file the user gave, or one :class:`vo.errors.KartvoError` (``error``,
    default :class:`vo.errors.VOError`) naming the file and the problem: missing, a folder,
    binary or not UTF-8 (an image given where text belongs is named as one), unreadable.
    ``kind`` names the file in the message ("calibration file"); ``expected`` is appended to
    the not-text message (e.g. "; expected TUM or KITTI text")."""
    from vo.errors import VOError

    err = error or VOError
    data = read_user_bytes(path, kind, err)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise err(f"not a {kind} ({_binary_kind(data, e)}){expected}", Path(path)) from None


# ---- output paths, checked before any long work starts --------------------------------------

def _resolved(p: str | Path) -> Path:
    return Path(os.path.realpath(os.path.expanduser(str(p))))  # symlinks to an input count


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def _check_parent(p: Path) -> None:
    from vo.errors import VOError

    parent = p.parent
    if parent.is_dir():
        if not os.access(parent, os.W_OK | os.X_OK):
            raise VOError(f"folder {parent} is not writable", p)
        return
    for up in (parent, *parent.parents):  # name the part of the path that is wrong
        if up.exists():
            if not up.is_dir():
                raise VOError(f"{up} is a file, not a folder", p)
            break
    raise VOError(f"folder {parent} does not exist (create it first)", p)


# Files the frame-source readers read (vo.sources): inside an input folder these are the
# dataset's own, never replaced; other files there (an earlier output) follow the usual rules.
_DATASET_FILES = {"poses.txt", "groundtruth.txt", "times.txt", "frames.csv", "rgb.txt",
                  "data.csv", "recording.json", "controls.csv", "manifest.json", "COMPLETE",
                  "labels.json", "lane_labels.json", "steering.csv", "sensor.yaml"}


def _is_dataset_file(f: Path, root: Path) -> bool:
    from vo.sources.imageio import CALIB_NAMES, IMAGE_EXTS

    rel = f.relative_to(root)
    return (f.name in _DATASET_FILES or f.name in CALIB_NAMES
            or f.suffix.lower() in IMAGE_EXTS or f.suffix.lower() in (".catalog", ".mp4",
                                                                      ".avi", ".mov", ".mkv")
            or f.name.endswith(".catalog_manifest") or "groundtruth" in rel.parts[:-1]
            or len(rel.parts) > 1 and rel.parts[0] in ("images", "poses", "sequences", "mav0"))


def check_output_file(path: str | Path, option: str = "-o", *,
                      inputs: Iterable[str | Path | None] = (), overwrite: bool | None = None,
                      replaceable: Callable[[Path], bool] | None = None,
                      kind: str = "output") -> Path:
    """Check that ``path`` can be written as a file, before any work starts; return it.

    Raises :class:`vo.errors.VOError` naming the path when it is a folder, its folder does not
    exist, it is one of ``inputs`` or an existing file of the dataset in an input folder
    (ground truth, calibration, images, logs ...: never overwritten), or - for commands with
    an ``--overwrite`` flag (``overwrite`` not ``None``) - it exists, ``overwrite`` is false
    and ``replaceable(path)`` does not say it is an earlier output of the same ``kind``.
    """
    from vo.errors import VOError

    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise VOError(f"{option} needs a file name", p)
    if p.is_dir():
        raise VOError(f"is a folder; {option} needs a file name (e.g. {p / 'out'}...)", p)
    _check_parent(p)
    rp = _resolved(p)
    for inp in inputs:
        if inp is None or str(inp).startswith("synthetic:"):
            continue
        ri = _resolved(inp)
        if rp == ri or (p.exists() and ri.is_dir() and _inside(rp, ri)
                        and _is_dataset_file(rp, ri)):
            raise VOError(f"is an input of this command; {option} would overwrite it", p)
    if p.exists() and overwrite is False and not (replaceable is not None and replaceable(p)):
        raise VOError(f"exists and is not a {kind} kartvo wrote; pass --overwrite to replace "
                      "it", p)
    return p


def check_output_dir(path: str | Path, option: str = "-o", *,
                     inputs: Iterable[str | Path | None] = ()) -> Path:
    """Check that ``path`` can be (or already is) a folder to write into, before any work
    starts; the folder itself may be missing (it is created) but not its parent. Raises
    :class:`vo.errors.VOError` when it is a file, its parent does not exist, or it is one of
    ``inputs``."""
    from vo.errors import VOError

    p = Path(path)
    if str(path) == "":
        raise VOError(f"{option} needs a folder name", p)
    if p.exists() and not p.is_dir():
        raise VOError(f"is a file; {option} needs a folder", p)
    if not p.exists():
        _check_parent(p)
    elif not os.access(p, os.W_OK | os.X_OK):
        raise VOError("folder is not writable", p)
    rp = _resolved(p)
    for inp in inputs:
        if inp is not None and not str(inp).startswith("synthetic:") and _resolved(inp) == rp:
            raise VOError(f"is an input folder of this command; {option} would write into it", p)
    return p


def loads_as(loader: Callable[[Path], Any]) -> Callable[[Path], bool]:
    """A ``replaceable`` test for :func:`check_output_file`: true if ``loader(path)`` reads the
    existing file without an error (so it is an earlier output of that kind)."""
    def test(p: Path) -> bool:
        from vo.errors import KartvoError

        try:
            loader(p)
        except (KartvoError, OSError, ValueError):
            return False
        return True

    return test


def _head(p: Path, n: int = 4096) -> bytes:
    if is_special_file(p):
        return b""
    try:
        with open(p, "rb") as f:
            return f.read(n)
    except OSError:
        return b""


def starts_with(prefix: str | bytes, mark: str | bytes = b"") -> Callable[[Path], bool]:
    """A ``replaceable`` test for :func:`check_output_file`: the existing file begins with
    ``prefix`` (a header kartvo writes, e.g. a CSV's column names) and, if given, holds
    ``mark`` in its first 4 KiB."""
    pre = prefix.encode() if isinstance(prefix, str) else prefix
    mk = mark.encode() if isinstance(mark, str) else mark

    def test(p: Path) -> bool:
        head = _head(p)
        return head.startswith(pre) and mk in head

    return test


def json_with(*keys: str, format: str | None = None) -> Callable[[Path], bool]:
    """A ``replaceable`` test: the existing file is a JSON object with all ``keys`` (and, if
    given, ``"format": format``), i.e. a report of the kind the command writes."""
    def test(p: Path) -> bool:
        if is_special_file(p):
            return False
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return (isinstance(d, dict) and all(k in d for k in keys)
                and (format is None or d.get("format") == format))

    return test


def is_matplotlib_figure(p: Path) -> bool:
    """True if ``p`` is a figure matplotlib wrote (its PNG/PDF/SVG/PS metadata names it): an
    earlier plot, never a user's photo or drawing."""
    return b"matplotlib" in _head(p, 8192).lower()


PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff",
                 ".webp")  # what matplotlib's Agg backend writes


def check_plot_file(path: str | Path, option: str = "--plot", *,
                    inputs: Iterable[str | Path | None] = (), overwrite: bool = False) -> Path:
    """:func:`check_output_file` for a figure, and its name must say a format matplotlib
    writes (else savefig fails only after the work is done). An existing file is replaced
    only if it is a matplotlib figure (an earlier plot) or ``overwrite`` is true."""
    from vo.errors import VOError

    p = check_output_file(path, option, inputs=inputs, overwrite=overwrite,
                          replaceable=is_matplotlib_figure, kind="figure")
    if p.suffix.lower() not in PLOT_SUFFIXES:
        raise VOError(f"{option} needs a figure file name ending in "
                      f"{', '.join(PLOT_SUFFIXES[:3])} ...", p)
    return p

"""Small helpers shared by every package's command-line module: parser, logging, progress bars."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_QUIET = False


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An ``argparse`` parser with the options every command has (``--quiet``, ``--verbose``)."""
    p = argparse.ArgumentParser(prog=f"kartvo {prog}", description=description)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def apply_common(args: argparse.Namespace) -> None:
    """Set the log level and progress-bar switch from ``--quiet`` / ``--verbose``."""
    global _QUIET
    _QUIET = bool(getattr(args, "quiet", False))
    level = logging.WARNING if _QUIET else logging.INFO
    if getattr(args, "verbose", False):
        level = logging.DEBUG
    logging.getLogger().setLevel(level)


def progress(it: Iterable[T], total: int | None = None, desc: str = "", unit: str = "frame",
             ) -> Iterator[T]:
    """A tqdm progress bar on stderr unless ``--quiet`` was given (or tqdm is missing)."""
    if _QUIET:
        yield from it
        return
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        yield from it
        return
    # disable=None: no bar when stderr is not a terminal (logs and CI stay readable)
    yield from tqdm(it, total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=False,
                    disable=None, mininterval=0.5)


def parse_frames(text: str) -> slice:
    """``--frames START:STOP[:STEP]`` (a Python slice of frame positions, e.g. ``0:254``,
    ``254:``, ``-100:``) as a ``slice``; a one-line :class:`vo.errors.VOError` otherwise."""
    from vo.errors import VOError

    parts = str(text).strip().split(":")
    if len(parts) not in (2, 3):
        raise VOError(f"--frames wants START:STOP (a Python slice such as 0:254 or 254:), "
                      f"got {text!r}")
    try:
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise VOError(f"--frames wants whole numbers as START:STOP, got {text!r}") from None
    if len(vals) == 3 and vals[2] is not None and vals[2] <= 0:
        raise VOError(f"--frames step must be positive, got {text!r}")
    return slice(*vals)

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

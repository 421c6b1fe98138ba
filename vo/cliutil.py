"""Small helpers shared by every package's command-line module: parser, logging, progress bars."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable, Iterator
from typing import TypeVar

from vo.errors import KartvoError

T = TypeVar("T")

_QUIET = False


class UsageError(KartvoError):
    """A bad command line (unknown option, a value of the wrong type ...)."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line raises :class:`UsageError` (one line from the
    dispatcher, exit code 2) instead of printing the usage and calling ``sys.exit``."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An ``argparse`` parser with the options every command has (``--quiet``, ``--verbose``).
    Command-line errors raise :class:`UsageError` (a :class:`KartvoError`)."""
    p = _Parser(prog=f"kartvo {prog}", description=description)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def add_overwrite_option(p: argparse.ArgumentParser) -> None:
    """``--overwrite`` for a command whose output files may already exist. Without it an
    existing file is replaced only when it is recognisably an earlier output of the same kind
    (see :func:`vo.fileio.check_output_file`); a user's other files never are."""
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing output files even if kartvo did not write them")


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


def add_config_options(p: argparse.ArgumentParser, section: str | None = None,
                       presets: bool = False, default_preset: str | None = None,
                       preset_names: Iterable[str] = (), preset_note: str = "") -> None:
    """``--config FILE.toml`` (repeatable), ``--set section.key=value`` (repeatable) and, with
    ``presets``, ``--preset NAME|FILE``: the project-wide settings options (:mod:`vo.settings`).
    ``section`` is the command's own config section: ``--set key=value`` and keys outside any
    table of a ``--config`` file mean that section. Build the config with
    :func:`config_from_args`. ``preset_note`` ends the ``--preset`` help (a command whose
    default preset is decided later says so there)."""
    own = f" (bare keys mean [{section}])" if section else ""
    if presets:
        names = ", ".join(preset_names) or "`kartvo config presets` lists them"
        p.add_argument("--preset", default=default_preset, metavar="NAME|FILE",
                       help=f"settings preset: a name ({names}) or a TOML file of the --config "
                            "shape" + (f" (default {default_preset})" if default_preset else "")
                            + preset_note)
    p.add_argument("--config", action="append", default=[], metavar="FILE.toml",
                   help="settings file, one table per package ([vo], [lane], [retrieval], "
                        f"[map], [drive]){own}; repeatable, later files win")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help=f"override one setting, e.g. --set vo.ratio=0.8{own}; repeatable, "
                        "applied after --config")
    p.set_defaults(config_section=section)


def settings_from_args(args: argparse.Namespace):
    """The layered :class:`vo.settings.Settings` of ``--preset``, ``--config`` and ``--set``;
    every value of every section is checked here, before any work starts."""
    from vo.settings import Settings

    return Settings.from_sources(getattr(args, "preset", None), getattr(args, "config", []) or [],
                                 getattr(args, "set", []) or [],
                                 getattr(args, "config_section", None))


def config_from_args(args: argparse.Namespace, section: str | None = None, **overrides: object):
    """Section ``section``'s config dataclass (default: the command's own section) from
    ``--preset`` / ``--config`` / ``--set``, then ``overrides`` (the command's own options;
    ``None`` = not given)."""
    from vo.errors import VOError

    section = section or getattr(args, "config_section", None)
    if section is None:
        raise VOError("config_from_args needs a section (add_config_options(p, section))")
    return settings_from_args(args).build(section, **overrides)

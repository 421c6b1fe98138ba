"""Error types. Every package derives its own error from :class:`KartvoError`.

The ``kartvo`` command turns any :class:`KartvoError` into a one-line message and a non-zero exit
code, so raise these (naming the file or frame at fault) for anything a user can cause.
"""

from __future__ import annotations

from pathlib import Path


class KartvoError(Exception):
    """Base of all errors a user can cause (bad input, bad settings)."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class VOError(KartvoError):
    """Bad input to, or failure of, the visual-odometry layer."""

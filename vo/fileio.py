"""Atomic file writes: a temp file in the same folder, then rename (no half files on a crash)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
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

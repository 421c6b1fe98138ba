"""The frame type every source yields, and the protocol a source implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from vo.camera import PinholeCamera

if TYPE_CHECKING:
    from vo.trajectory import Trajectory


@dataclass(frozen=True)
class Frame:
    """One image with its time and camera. ``gt_pose`` is camera-to-world (4×4) when known."""

    index: int
    timestamp: float
    image: np.ndarray
    camera: PinholeCamera
    gt_pose: np.ndarray | None = None


@runtime_checkable
class FrameSource(Protocol):
    """An iterable of :class:`Frame` with ``len()`` where known.

    ``camera`` is the calibration of every frame; ``groundtruth`` the ground-truth trajectory
    (camera-to-world, one pose per frame index in ``frame_indices`` order) or ``None``.
    Frames that cannot be read are skipped with a logged warning, never raised mid-sequence.
    """

    path: Path
    camera: PinholeCamera

    def __iter__(self) -> Iterator[Frame]: ...

    def __len__(self) -> int: ...

    @property
    def groundtruth(self) -> Trajectory | None: ...

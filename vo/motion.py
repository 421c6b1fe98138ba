"""The VO's constant-velocity motion model: the pose of a frame predicted from the last two
tracked frames.

The step between those two frames is repeated in time when the timestamps increase (so a
dropped frame means a longer step, at most 5 steps), else once per frame (up to 5 missed
frames). The prediction seeds tracking by projection, scales recovered poses and fills frames
that cannot be tracked; its speed gives a restarted map its first baseline.
"""

from __future__ import annotations

import numpy as np

from vo.pose import inv_T, scaled_motion

__all__ = ["MotionModel"]


class MotionModel:
    """(frame, timestamp, T_cw) of the last two tracked frames, and what follows from them."""

    def __init__(self) -> None:
        self._last: list[tuple[int, float, np.ndarray]] = []

    @property
    def has_velocity(self) -> bool:
        """Two tracked frames are known."""
        return len(self._last) >= 2

    @property
    def last_frame(self) -> int | None:
        """The last tracked frame (``None``: none yet)."""
        return self._last[-1][0] if self._last else None

    def remember(self, frame: int, t: float, T: np.ndarray) -> None:
        """``frame`` (timestamp ``t``, NaN if unknown) was tracked at pose ``T`` (T_cw)."""
        self._last = (self._last + [(frame, t, T.copy())])[-2:]

    def predict(self, frame: int, t: float, with_velocity: bool,
                fallback: np.ndarray | None) -> np.ndarray:
        """Constant-velocity pose of ``frame`` (timestamp ``t``): in time when the timestamps
        increase, else per frame. Without ``with_velocity`` (no map yet) or with one tracked
        frame, that frame's pose; with none, ``fallback`` (or the identity)."""
        if not self._last:
            return fallback.copy() if fallback is not None else np.eye(4)
        f1, t1, T1 = self._last[-1]
        if len(self._last) < 2 or not with_velocity:
            return T1.copy()
        f0, t0, T0 = self._last[-2]
        step = T1 @ inv_T(T0)
        if np.isfinite([t0, t1, t]).all() and t1 > t0 and t >= t1:
            return scaled_motion(step, min((t - t1) / (t1 - t0), 5.0)) @ T1
        if f1 - f0 != 1:
            return T1.copy()
        T = T1.copy()
        for _ in range(max(1, min(frame - f1, 5))):   # constant velocity, per missed frame
            T = step @ T
        return T

    def speed(self) -> tuple[float, bool] | None:
        """Speed over the last two tracked frames, in map units per second (``True``: the
        timestamps increase) or per frame (``False``); ``None`` without two such frames."""
        if len(self._last) < 2:
            return None
        (f0, t0, T0), (f1, t1, T1) = self._last
        d = float(np.linalg.norm(inv_T(T1)[:3, 3] - inv_T(T0)[:3, 3]))
        if np.isfinite([t0, t1]).all() and t1 > t0:
            return d / (t1 - t0), True
        return (d / (f1 - f0), False) if f1 > f0 else None

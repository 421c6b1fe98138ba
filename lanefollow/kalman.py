"""A Kalman filter over each boundary's line parameters, to bridge frames where it is not seen
(the seed study's second proposed improvement, never built there).

A boundary is the line (x - cx) cos(a) + (y - cy) sin(a) = rho about the image centre, with a its
angle from the vertical (as in :mod:`lanefollow.lines`); the state is (a, rho, da, drho) per
frame, constant velocity with damped velocity while unobserved. A measurement far outside the
prediction (gate) is refused up to three times in a row, then the track restarts on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lanefollow.boundaries import LaneBoundaries
from lanefollow.config import LaneConfig
from lanefollow.lines import Segment, clip_line

GATE_SIGMA = 5.0
MAX_REFUSED = 3
VELOCITY_DAMPING = 0.7


def line_params(seg: Segment, cx: float, cy: float) -> tuple[float, float]:
    x1, y1, x2, y2 = seg
    a = math.atan2(x2 - x1, y1 - y2)
    return a, (x1 - cx) * math.cos(a) + (y1 - cy) * math.sin(a)


def line_segment(a: float, rho: float, cx: float, cy: float, y_bottom: float, y_top: float,
                 width: int) -> Segment | None:
    """The line's part between two rows, clipped to the image columns."""
    c, s = math.cos(a), math.sin(a)
    if abs(c) < 1e-6:
        return None
    # x at row y: (x - cx) c + (y - cy) s = rho
    x_ref = cx + (rho - (y_bottom - cy) * s) / c
    return clip_line(a, x_ref, y_bottom, (0.0, y_top, width - 1.0, y_bottom))


@dataclass
class _Track:
    x: np.ndarray          # state (4,)
    P: np.ndarray          # covariance (4, 4)
    rows: tuple[float, float]
    missed: int = 0
    refused: int = 0


class BoundaryTracker:
    """Smooths and bridges the two boundaries over time; ``update`` once per frame."""

    def __init__(self, cfg: LaneConfig) -> None:
        self.cfg = cfg
        self.tracks: dict[str, _Track | None] = {"left": None, "right": None}

    def reset(self) -> None:
        self.tracks = {"left": None, "right": None}

    def _noise(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        r = 0.5 * height  # converts px to the angle that moves a line end by that much
        q_px, m_px = self.cfg.kalman_process, self.cfg.kalman_measure
        Q = np.diag([(q_px / r) ** 2 * 0.25, (q_px ** 2) * 0.25, (q_px / r) ** 2, q_px ** 2])
        R = np.diag([(m_px / r) ** 2, m_px ** 2])
        return Q, R

    def update(self, b: LaneBoundaries, width: int, height: int) -> LaneBoundaries:
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
        Q, R = self._noise(width, height)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = 1.0
        H = np.eye(2, 4)
        out: dict[str, Segment | None] = {}
        notes = []
        for side, seg in (("left", b.left), ("right", b.right)):
            tr = self.tracks[side]
            if tr is not None:  # predict
                tr.x = F @ tr.x
                tr.P = F @ tr.P @ F.T + Q
            if seg is not None:
                z = np.array(line_params(seg, cx, cy))
                rows = (seg[1], seg[3])
                if tr is None:
                    tr = _Track(np.array([z[0], z[1], 0.0, 0.0]),
                                np.diag([R[0, 0], R[1, 1], Q[2, 2] * 4, Q[3, 3] * 4]), rows)
                    self.tracks[side] = tr
                else:
                    S = H @ tr.P @ H.T + R
                    y = z - H @ tr.x
                    d2 = float(y @ np.linalg.solve(S, y))
                    if d2 > GATE_SIGMA ** 2 and tr.refused < MAX_REFUSED:
                        tr.refused += 1
                        seg = None
                        notes.append(f"{side} refused (jump)")
                    else:
                        if d2 > GATE_SIGMA ** 2:  # persistent: restart on the new line
                            tr.x = np.array([z[0], z[1], 0.0, 0.0])
                            tr.P = np.diag([R[0, 0], R[1, 1], Q[2, 2] * 4, Q[3, 3] * 4])
                        else:
                            K = tr.P @ H.T @ np.linalg.inv(S)
                            tr.x = tr.x + K @ y
                            tr.P = (np.eye(4) - K @ H) @ tr.P
                        tr.refused = 0
                        tr.missed = 0
                        tr.rows = rows
            if seg is None and tr is not None:
                tr.missed += 1
                tr.x[2:] *= VELOCITY_DAMPING
                if tr.missed > self.cfg.kalman_bridge:
                    self.tracks[side] = None
                    tr = None
                    notes.append(f"{side} lost")
                else:
                    notes.append(f"{side} bridged ({tr.missed})")
            if tr is None:
                out[side] = None
            else:
                out[side] = line_segment(float(tr.x[0]), float(tr.x[1]), cx, cy,
                                         max(tr.rows), min(tr.rows), width)
        reason = b.reason + ("; kalman: " + ", ".join(notes) if notes else "")
        return LaneBoundaries(out["left"], out["right"], b.confidence, reason)

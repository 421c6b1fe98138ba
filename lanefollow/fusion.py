"""Decision making: the side cameras' off-track values override the centre camera's steer
(seed study, uni-modal fusion with priorities).

* S_Left or S_Right non-zero: that value goes to the kart (steer away from the boundary).
* both non-zero: ``both_sides_rule`` — ``right`` (the seed's choice, S_Right wins; it had false
  positives from tyre marks on one side), ``left``, ``larger`` (larger magnitude) or ``cancel``
  (their sum).
* both zero: the centre camera's steer; without one, the last steer is held for ``hold_frames``
  frames, then the kart stops (seed Part 1).
Throttle is lower in turns. Every command says where it came from and why.
"""

from __future__ import annotations

from lanefollow.config import LaneConfig
from lanefollow.steer import SteerCommand


def throttle_for(steer: float, cfg: LaneConfig) -> float:
    return cfg.throttle_turn if abs(steer) > cfg.turn_threshold else cfg.throttle_straight


def side_priority(s_left: float, s_right: float, rule: str) -> tuple[float, str] | None:
    """The off-track steer and why, or None when neither side camera sees a boundary."""
    if s_left == 0.0 and s_right == 0.0:
        return None
    if s_left != 0.0 and s_right != 0.0:
        if rule == "right":
            return s_right, "both side cameras see a boundary; S_Right has priority"
        if rule == "left":
            return s_left, "both side cameras see a boundary; S_Left has priority"
        if rule == "larger":
            v = s_right if abs(s_right) >= abs(s_left) else s_left
            return v, "both side cameras see a boundary; the closer one wins"
        return s_left + s_right, "both side cameras see a boundary; values summed"
    if s_right != 0.0:
        return s_right, f"left boundary close (S_Right {s_right:.2f})"
    return s_left, f"right boundary close (S_Left {s_left:.2f})"


class Fusion:
    """Stateful because of the hold-then-stop rule."""

    def __init__(self, cfg: LaneConfig) -> None:
        self.cfg = cfg
        self.last: float | None = None
        self.held = 0

    def __call__(self, centre: float | None, centre_reason: str, s_left: float = 0.0,
                 s_right: float = 0.0) -> SteerCommand:
        cfg = self.cfg
        side = side_priority(s_left, s_right, cfg.both_sides_rule)
        if side is not None:
            v, why = side
            v = max(-1.0, min(1.0, v))
            source = "offtrack-left" if v > 0 else "offtrack-right"
            self.last, self.held = v, 0
            return SteerCommand(v, cfg.throttle_turn, source, why)
        if centre is not None:
            self.last, self.held = centre, 0
            return SteerCommand(centre, throttle_for(centre, cfg), "centre", centre_reason)
        if self.last is not None and self.held < cfg.hold_frames:
            self.held += 1
            return SteerCommand(self.last, cfg.throttle_turn, "hold",
                                f"no boundary ({centre_reason}); holding the last steer "
                                f"({self.held}/{cfg.hold_frames})")
        return SteerCommand(0.0, 0.0, "stop", f"no boundary ({centre_reason}); stopped")

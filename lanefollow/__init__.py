"""kartvo.lanefollow — lane-boundary perception, steering, CAN and the closed-loop simulator."""

from vo.errors import KartvoError


class LaneError(KartvoError):
    """Bad input to, or failure of, the lane-following layer."""


__all__ = ["LaneError"]

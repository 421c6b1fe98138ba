"""kartvo.vo — monocular visual odometry: frame sources, cameras, features, pose, trajectories."""

from vo.errors import KartvoError, VOError

__all__ = ["KartvoError", "VOError"]

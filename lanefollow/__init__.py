"""kartvo.lanefollow — lane-boundary perception, steering, CAN and the closed-loop simulator."""

from vo.errors import KartvoError


class LaneError(KartvoError):
    """Bad input to, or failure of, the lane-following layer."""


_LAZY = {
    "LaneBoundaries": "lanefollow.boundaries",
    "LaneDetector": "lanefollow.boundaries",
    "LaneConfig": "lanefollow.config",
    "load_config": "lanefollow.config",
    "SteerCommand": "lanefollow.steer",
    "LanePipeline": "lanefollow.pipeline",
}


def __getattr__(name: str):  # lazy, so `import lanefollow` stays cheap (no OpenCV)
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lanefollow' has no attribute {name!r}")


__all__ = ["LaneError", *_LAZY]

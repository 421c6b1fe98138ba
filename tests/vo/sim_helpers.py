"""Small shared helpers for the synthetic-world tests (scenes are cached per process)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from vo.sim.scene import Scene, make_scene


@lru_cache(maxsize=8)
def scene(track: str = "utrack", seed: int = 1, nuisances: str = "none", laps: float = 1.0,
          fps: float = 10.0, speed: float = 4.0, cameras: str = "centre,left,right") -> Scene:
    return make_scene(track=track, laps=laps, seed=seed, nuisances=nuisances, fps=fps,
                      speed=speed, cameras=cameras)


def rel_rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra @ Rb.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))

"""Frames rendered on the fly from the synthetic kart world (``vo.sim``), with ground truth.

Spec: ``synthetic:TRACK?key=value&...``, for example ``synthetic:utrack?laps=1&seed=1``.
Keys: ``laps``, ``seed``, ``cam`` (centre|left|right), ``direction`` (ccw|cw), ``profile``
(centred|edge|zigzag), ``preset`` (kart|gokart), ``fps``, ``speed``, ``nuisances``
(default|none|harsh), ``width``, ``height``, ``frames`` (stop after this many). Defaults are those
of ``kartvo sim render`` (30 fps at 2 m/s) except ``laps`` = 1.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from vo.camera import PinholeCamera
from vo.errors import VOError
from vo.sources.base import Frame
from vo.trajectory import Trajectory

_INT = {"seed", "width", "height", "frames"}
_FLOAT = {"laps", "fps", "speed"}
_STR = {"cam", "direction", "profile", "preset", "nuisances"}


def parse_spec(spec: str) -> tuple[str, dict]:
    s = str(spec)
    if s.startswith("synthetic:"):
        s = s[len("synthetic:"):]
    track, _, query = s.partition("?")
    track = track.strip() or "utrack"
    opts: dict = {}
    for k, v in parse_qsl(query, keep_blank_values=True):
        try:
            if k in _INT:
                opts[k] = int(v)
            elif k in _FLOAT:
                opts[k] = float(v)
            elif k in _STR:
                opts[k] = v
            else:
                raise VOError(f"unknown synthetic-source option {k!r}; known: "
                              f"{', '.join(sorted(_INT | _FLOAT | _STR))}")
        except ValueError:
            raise VOError(f"synthetic-source option {k}={v!r} is not a number") from None
    return track, opts


def detect(path: str | Path) -> bool:
    return str(path).startswith("synthetic:")


class SyntheticSource:
    def __init__(self, spec: str, camera: PinholeCamera | None = None, **kw) -> None:
        from vo.sim.scene import make_scene

        track, opts = parse_spec(spec)
        opts.update({k: v for k, v in kw.items() if k in _INT | _FLOAT | _STR})
        self.cam = opts.pop("cam", "centre")
        frames = opts.pop("frames", None)
        opts.setdefault("laps", 1.0)
        self.path = Path(str(spec))
        self.scene = make_scene(track=track, cameras=(self.cam,), max_frames=frames, **opts)
        self.camera = self.scene.spec(self.cam).camera
        if camera is not None and (camera.width, camera.height) != self.camera.size:
            raise VOError("a camera given for a synthetic source must match its image size")
        d = self.scene.drive
        self.controls = {"timestamp": d.t.copy(), "steer": d.steer.copy(),
                         "throttle": d.throttle.copy(), "brake": d.brake.copy()}

    def __len__(self) -> int:
        return len(self.scene.drive)

    @property
    def groundtruth(self) -> Trajectory:
        return Trajectory(self.scene.drive.t, self.scene.camera_poses(self.cam))

    @property
    def lanes(self) -> list[dict]:
        c = self.camera
        out = []
        for i in range(len(self)):
            left, right = self.scene.lane_labels(i, self.cam)
            out.append({"file": f"{self.cam}/images/{i:06d}.png", "width": c.width,
                        "height": c.height, "left": left, "right": right})
        return out

    @property
    def lateral(self) -> dict[str, np.ndarray]:
        return self.scene.lateral()

    def __iter__(self) -> Iterator[Frame]:
        poses = self.scene.camera_poses(self.cam)
        for i in range(len(self)):
            yield Frame(index=i, timestamp=float(self.scene.drive.t[i]),
                        image=self.scene.render(i, self.cam), camera=self.camera,
                        gt_pose=poses[i])


def open(path: str | Path, camera: PinholeCamera | None = None, **kw) -> SyntheticSource:  # noqa: A001
    return SyntheticSource(str(path), camera=camera, **kw)

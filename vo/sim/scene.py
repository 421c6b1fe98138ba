"""A scene: track + world + rig + drive, able to render any frame of any camera and give its
ground truth. Shared by the recording writer and the on-the-fly synthetic source."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vo.errors import VOError
from vo.sim.drive import Drive, lateral_truth, plan_drive, revisits
from vo.sim.labels import label_segment
from vo.sim.nuisances import FrameEffects, Nuisances, nuisance_preset
from vo.sim.render import CameraRenderer
from vo.sim.rig import CameraSpec, make_rig, rig_from_dict
from vo.sim.track import Track, load_track
from vo.sim.world import World, get_world

# Bump when the world or the renderer changes the pixels: a folder rendered by another version
# then counts as "other settings" and is not resumed with mismatching frames.
SIM_VERSION = 5


@dataclass
class Scene:
    track: Track
    world: World
    rig: list[CameraSpec]
    drive: Drive
    seed: int
    laps: float
    fps: float
    nuisances: Nuisances
    options: dict
    _renderers: dict = field(default_factory=dict)
    _effects: dict = field(default_factory=dict)
    _poses: dict = field(default_factory=dict)

    def spec(self, name: str) -> CameraSpec:
        for s in self.rig:
            if s.name == name:
                return s
        raise VOError(f"camera {name!r} is not in this rig ({', '.join(c.name for c in self.rig)})")

    def settings(self) -> dict:
        return {"track": self.track.name, "laps": self.laps, "seed": self.seed, **self.options,
                "nuisances": self.nuisances.to_dict(), "sim_version": SIM_VERSION}

    def camera_poses(self, name: str) -> np.ndarray:
        if name not in self._poses:
            T_bc = self.spec(name).T_body_cam
            self._poses[name] = np.stack([self.drive.body_pose(i) @ T_bc
                                          for i in range(len(self.drive))])
        return self._poses[name]

    def renderer(self, name: str) -> CameraRenderer:
        if name not in self._renderers:
            spec = self.spec(name)
            margin = 0
            if self.nuisances.vibration > 0:
                amp = max(np.abs(self.drive.pitch).max(), np.abs(self.drive.roll).max())
                margin = int(np.ceil(spec.camera.fx * np.tan(amp * 1.5))) + 3
            self._renderers[name] = CameraRenderer(self.world, spec, margin)
            idx = [c.name for c in self.rig].index(name)
            self._effects[name] = FrameEffects(self.nuisances, self.seed, spec.camera.width,
                                               spec.camera.height, idx, self.fps)
        return self._renderers[name]

    def render(self, i: int, name: str) -> np.ndarray:
        """The BGR image of frame ``i`` of camera ``name``."""
        r = self.renderer(name)
        T = self.camera_poses(name)[i]
        R = T[:3, :3] if self.nuisances.vibration > 0 else None
        img = r.render(T[:3, 3], float(self.drive.yaw[i]), R)
        return with_frame_effects(img, self._effects[name], self.nuisances, r.cam, T,
                                  self.world.sun, float(self.options.get("speed", 2.0)), i)

    def lane_labels(self, i: int, name: str) -> tuple[list[float] | None, list[float] | None]:
        spec = self.spec(name)
        T = self.camera_poses(name)[i]
        d = self.drive
        return tuple(label_segment(self.track, self.world.painted, T, spec.camera,
                                   float(d.s[i]), d.sigma, d.lane, side)
                     for side in ("left", "right"))

    def lateral(self) -> dict[str, np.ndarray]:
        return lateral_truth(self.track, self.drive)

    def revisits(self) -> list[tuple[int, int, float]]:
        return revisits(self.drive)


def make_scene(track: str = "utrack", laps: float = 1, seed: int = 1, direction: str = "ccw",
               profile: str = "centred", preset: str = "kart",
               cameras: tuple[str, ...] | list[str] | str = ("centre", "left", "right"),
               fps: float = 30.0, speed: float = 2.0, nuisances: str | Nuisances = "default",
               width: int | None = None, height: int | None = None,
               max_frames: int | None = None, rig: list[CameraSpec] | dict | None = None,
               ) -> Scene:
    """Build the scene (the world is cached per track, seed and nuisances). ``rig`` (camera
    specs, or a dict as :func:`vo.sim.rig.rig_from_dict` reads) replaces the preset's cameras."""
    if isinstance(cameras, str):
        cameras = tuple(c.strip() for c in cameras.split(",") if c.strip())
    try:
        laps = float(laps)
        seed = int(seed)
    except (TypeError, ValueError):
        raise VOError(f"laps and seed must be numbers, got {laps!r}, {seed!r}") from None
    if laps <= 0:
        raise VOError(f"lap count must be positive, got {laps:g}")
    tr = load_track(track)
    nz = nuisance_preset(nuisances)
    if rig is None:
        rig = make_rig(preset, tuple(cameras), width, height)
    elif isinstance(rig, dict):
        rig = rig_from_dict(rig)
    rig = list(rig)
    centre_h = next((c.z for c in rig if c.name == "centre"), rig[0].z)
    drv = plan_drive(tr, laps, direction, profile, fps, speed, seed, nz.vibration, centre_h,
                     preset, max_frames)
    world = get_world(track, seed, nz)
    opts = {"direction": direction, "profile": profile, "preset": preset,
            "cameras": [c.name for c in rig], "fps": float(fps), "speed": float(speed),
            "width": width, "height": height, "max_frames": max_frames,
            "rig": {c.name: c.intrinsics_dict() for c in rig}}
    return Scene(track=tr, world=world, rig=rig, drive=drv, seed=seed, laps=laps, fps=float(fps),
                 nuisances=nz, options=opts)


def with_frame_effects(img: np.ndarray, effects, nuisances, cam, T_wc: np.ndarray,
                       sun_world: np.ndarray, speed: float, frame: int) -> np.ndarray:
    """``img`` with the frame nuisances (glare towards the sun, exposure, noise, motion blur at
    ``speed`` m/s) of frame ``frame``, for a camera with pose ``T_wc`` (camera-to-world)."""
    n = nuisances
    if not (n.glare > 0 or n.exposure > 0 or n.noise > 0 or n.motion_blur > 0):
        return img
    dc = T_wc[:3, :3].T @ sun_world
    sun = None
    if dc[2] > 1e-3:
        sun = (cam.fx * dc[0] / dc[2] + cam.cx, cam.fy * dc[1] / dc[2] + cam.cy, float(dc[2]))
    blur = speed * n.motion_blur * cam.fx / 1.5
    return effects.apply(img, frame, sun, blur)

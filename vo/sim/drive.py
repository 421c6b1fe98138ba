"""The kart's drive along the ego lane: lateral profile, poses per frame, controls and vibration.

Direction ``ccw`` drives the track in its file's direction (counter-clockwise for the oval),
``cw`` the other way. The lateral profile gives the kart reference point's offset from the
ego-lane centre (positive = right): ``centred`` (a 2 cm natural wander), ``edge`` (long stretches
about 35 cm off-centre, alternating sides), ``zigzag`` (±30 cm, 8 m period).

Controls are what a driver would have commanded to follow that path: steer from a kinematic
bicycle model (steer = -atan(wheelbase * path curvature) / max steering angle, positive = right,
clipped to [-1, 1]), a cruise throttle with small human jitter, no brake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vo.errors import VOError
from vo.sim.nuisances import vibration
from vo.sim.rig import rot_x, rot_y, rot_z
from vo.sim.track import Track

PROFILES = ("centred", "edge", "zigzag")
WHEELBASE = {"kart": 0.50, "gokart": 1.05}
MAX_STEER_DEG = 25.0


@dataclass
class Drive:
    """Per-frame state of the kart (arrays of length N)."""

    t: np.ndarray            # timestamps (s)
    s: np.ndarray            # centre-line arc length (file direction, unwrapped)
    d: np.ndarray            # lateral of the kart reference point (m, left of file direction)
    xy: np.ndarray           # (N, 2) kart position
    yaw: np.ndarray          # (N,) heading (rad, ENU, CCW from east)
    sigma: int               # +1 file direction, -1 reverse
    lane: int
    pitch: np.ndarray        # vibration (rad)
    roll: np.ndarray
    heave: np.ndarray        # (m)
    steer: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    offset_right: np.ndarray  # (m) kart offset from the lane centre, positive = right
    path_len: float          # kart path length over one lap (m)

    def __len__(self) -> int:
        return len(self.t)

    def body_pose(self, i: int) -> np.ndarray:
        """Kart body-to-world 4×4 (x forward, y left, z up), vibration included."""
        T = np.eye(4)
        T[:3, :3] = rot_z(self.yaw[i]) @ rot_y(self.pitch[i]) @ rot_x(self.roll[i])
        T[:3, 3] = (self.xy[i, 0], self.xy[i, 1], self.heave[i])
        return T


def _profile(name: str, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    ph = rng.uniform(0, 2 * np.pi, 3)
    if name == "centred":
        return (0.02 * np.sin(2 * np.pi * s / 23.0 + ph[0])
                + 0.01 * np.sin(2 * np.pi * s / 7.0 + ph[1]))
    if name == "edge":
        return np.clip(0.5 * np.sin(2 * np.pi * s / 40.0 + ph[0]), -0.35, 0.35)
    if name == "zigzag":
        return 0.30 * np.sin(2 * np.pi * s / 8.0 + ph[0])
    raise VOError(f"unknown lateral profile {name!r}; known: {', '.join(PROFILES)}")


def plan_drive(track: Track, laps: float, direction: str = "ccw", profile: str = "centred",
               fps: float = 30.0, speed: float = 2.0, seed: int = 1, vib: float = 1.0,
               cam_height: float = 0.19, preset: str = "kart", max_frames: int | None = None,
               start_s: float = 0.0) -> Drive:
    if not (laps > 0 and np.isfinite(laps)):
        raise VOError(f"lap count must be positive, got {laps}")
    if not (fps > 0 and np.isfinite(fps)):
        raise VOError(f"fps must be positive, got {fps}")
    if not (speed > 0 and np.isfinite(speed)):
        raise VOError(f"speed must be positive, got {speed}")
    if direction not in ("ccw", "cw"):
        raise VOError(f"direction must be ccw or cw, got {direction!r}")
    sigma = 1 if direction == "ccw" else -1
    lane = track.ego_lane
    rng = np.random.default_rng([seed, 4242])
    # dense path over the laps (+ a little extra), then resample by the kart's own arc length
    step = 0.02
    u = np.arange(0.0, laps * track.length + 2.0, step)  # distance along the centre line
    s = start_s + sigma * u
    off = _profile(profile, u, rng)
    d = track.lane_centre_d(s, lane) - sigma * off
    p = track.point(s, d)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    lap_path = float(np.interp(track.length, u, cum))
    total = laps * lap_path
    n = int(np.floor(total / (speed / fps))) + 1
    if max_frames is not None:
        n = min(n, int(max_frames))
    dist = np.arange(n) * (speed / fps)
    uf = np.interp(dist, cum, u)
    sf = start_s + sigma * uf
    offf = np.interp(uf, u, off)
    df = track.lane_centre_d(sf, lane) - sigma * offf
    xy = track.point(sf, df)
    # heading of the path: tangent from the dense path
    tang = np.gradient(p, axis=0)
    yaw_dense = np.unwrap(np.arctan2(tang[:, 1], tang[:, 0]))
    yaw = np.interp(uf, u, yaw_dense)
    kappa_dense = np.gradient(yaw_dense) / np.maximum(np.gradient(cum), 1e-9)
    kappa_dense = np.convolve(kappa_dense, np.ones(25) / 25, mode="same")
    kappa = np.interp(uf, u, kappa_dense)
    wb = WHEELBASE.get(preset, 0.5)
    steer = -np.degrees(np.arctan(wb * kappa)) / MAX_STEER_DEG
    jitter = np.convolve(rng.normal(0, 0.03, n + 20), np.ones(21) / 21, mode="same")[10:10 + n]
    steer = np.clip(steer + jitter, -1, 1)
    wobble = np.convolve(rng.normal(0, 0.02, n + 20), np.ones(21) / 21, "same")[10:10 + n]
    throttle = np.clip(0.30 + 0.05 * speed / 2.0 + 0.05 * np.abs(steer) + wobble, 0, 1)
    t = np.arange(n) / fps
    pitch, roll, heave = vibration(n, fps, speed, seed, vib, cam_height)
    return Drive(t=t, s=sf, d=df, xy=xy, yaw=yaw, sigma=sigma, lane=lane, pitch=pitch,
                 roll=roll, heave=heave, steer=steer, throttle=throttle, brake=np.zeros(n),
                 offset_right=offf, path_len=lap_path)


def lateral_truth(track: Track, drv: Drive) -> dict[str, np.ndarray]:
    """Per-frame lateral offset (cm, + = right of lane centre), heading error (deg, + = kart
    points right of the lane direction), lane width (cm) and lane curvature (1/m, + = the lane
    bends right as the kart drives it)."""
    lane_heading = track.heading_at(drv.s) + (np.pi if drv.sigma < 0 else 0.0)
    err = np.angle(np.exp(1j * (lane_heading - drv.yaw)))
    d_lane = track.lane_centre_d(drv.s, drv.lane)
    k = track.curvature_at(drv.s)
    k_lane = k / np.maximum(1 - k * d_lane, 1e-3)
    return {"lateral_offset_cm": drv.offset_right * 100.0,
            "heading_error_deg": np.degrees(err),
            "lane_width_cm": track.lane_width_at(drv.s) * 100.0,
            "curvature_1pm": -drv.sigma * k_lane}


def revisits(drv: Drive, radius: float = 1.0, max_heading_deg: float = 30.0
             ) -> list[tuple[int, int, float]]:
    """(index, earlier_index, distance) for frames within ``radius`` of a frame at least half a
    lap of driving earlier, heading within ``max_heading_deg`` (the nearest such frame)."""
    from scipy.spatial import cKDTree

    n = len(drv)
    if n < 2:
        return []
    step = np.linalg.norm(np.diff(drv.xy, axis=0), axis=1)
    odo = np.concatenate(([0.0], np.cumsum(step)))
    tree = cKDTree(drv.xy)
    out = []
    for i, js in enumerate(tree.query_ball_point(drv.xy, radius)):
        js = np.array([j for j in js if j < i and odo[i] - odo[j] > 0.5 * drv.path_len], int)
        if len(js) == 0:
            continue
        dh = np.abs(np.angle(np.exp(1j * (drv.yaw[js] - drv.yaw[i]))))
        js = js[dh < np.radians(max_heading_deg)]
        if len(js) == 0:
            continue
        dd = np.linalg.norm(drv.xy[js] - drv.xy[i], axis=1)
        k = int(np.argmin(dd))
        out.append((i, int(js[k]), float(dd[k])))
    return out

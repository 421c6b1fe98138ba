"""Closed-loop simulation: the production controller drives the simulated kart on a virtual bus.

Every camera frame is rendered from the synthetic world (``vo.sim.live``) at the kart's pose;
the same :class:`lanefollow.controller.Controller` as on the kart (grabbers with latest-frame
slots, lane pipeline, limits, CAN sender, watchdog) sends its frames on a python-can virtual
bus to :class:`lanefollow.sim.SimEcu`, which drives :class:`lanefollow.sim.KartModel`. The
simulation clock is separate from wall time: events (camera frames, control ticks, watchdog,
ECU) run in a fixed order at exact times, so a run is deterministic and as fast as the CPU
allows. A bus monitor logs every frame with its simulation time.

Latency is the real compute cost: the wall time from handing the newest frames to perception
until the command set is on the bus (the frames are captured at the tick's instant in
simulation). A tick whose compute took longer than the control period would have been dropped
on the kart and is counted in ``dropped_ticks``.

This module runs the loop; the report of a finished run (the report dict and series, fault
timings, the plot) is :mod:`lanefollow.simreport`.
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from lanefollow import LaneError
from lanefollow.can import CanLink, KartCodec, open_bus
from lanefollow.config import LaneConfig, load_config, with_overrides
from lanefollow.controller import ENGAGED, Controller
from lanefollow.drive_config import DriveConfig
from lanefollow.parts import Grabber
from lanefollow.sim import RC_CAR, FaultyBus, KartModel, KartParams, KartState, SimEcu
from lanefollow.simreport import SimResult, build_result
from vo.sim.indoor_live import is_indoor

if TYPE_CHECKING:
    from vo.sim.rig import CameraSpec

log = logging.getLogger(__name__)

FAULT_KINDS = ("stall", "deadbus", "heartbeat", "estop", "perception", "blind")
_FAULT = re.compile(r"^(?P<kind>[a-z]+)(?::(?P<cam>[a-z]+))?@(?P<t>[0-9.]+)(?:\+(?P<d>[0-9.]+))?$")
_IDS = itertools.count()


@dataclass(frozen=True)
class Fault:
    kind: str
    t: float                       # simulation time it starts (s)
    duration: float = math.inf     # s
    camera: str = "centre"

    def active(self, t: float) -> bool:
        return self.t <= t < self.t + self.duration


def parse_fault(spec: str) -> Fault:
    """``KIND[:CAMERA]@T[+DURATION]``: ``stall:left@5``, ``deadbus@5+0.5``, ``heartbeat@5``,
    ``estop@5``, ``perception@5``, ``blind:centre@5+1`` (times in simulated seconds)."""
    m = _FAULT.match(spec.strip())
    if m is None or m.group("kind") not in FAULT_KINDS:
        raise LaneError(f"bad fault spec {spec!r}: expected KIND[:CAMERA]@T[+DURATION] with KIND "
                        f"one of {', '.join(FAULT_KINDS)}, e.g. stall:centre@5 or blind:centre@4+1")
    cam = m.group("cam") or "centre"
    if cam not in ("centre", "left", "right"):
        raise LaneError(f"bad camera {cam!r} in fault spec {spec!r} (centre, left, right)")
    try:
        t = float(m.group("t"))
        d = float(m.group("d")) if m.group("d") else math.inf
    except ValueError:
        raise LaneError(f"bad time in fault spec {spec!r}") from None
    if d <= 0:
        raise LaneError(f"fault duration must be positive in {spec!r}")
    return Fault(m.group("kind"), t, d, cam)


@dataclass(frozen=True)
class SimOptions:
    track: str = "utrack"              # a vo.sim track, or indoor:STYLE[:SEED] (vo.sim.indoor_live:
    #                                    the small RC car's rig, 160x120 unless width/height say)
    laps: float = 1.0
    direction: str = "ccw"
    seed: int = 1                      # nuisance seed (frame effects, vibration; world too
    world_seed: int | None = None      # unless this is given: world nuisances from it)
    start_offset_m: float = 0.0        # + = right of the lane centre
    start_heading_deg: float = 0.0     # + = pointing right of the lane direction
    start_s: float = 0.0               # centre-line arc length of the start
    steer_method: str | None = "intercept"  # None: the lane settings' own (indoor: `auto`'s)
    width: int | None = 848            # centre camera size (the side cameras scale with it);
    height: int | None = 480           # None: the track's camera (848x480, indoor 160x120)
    nuisances: str = "default"
    fps: float = 30.0
    engage_at_s: float = 0.2
    max_time_s: float | None = None    # default: 3x a lap at cruise speed per lap
    faults: tuple[Fault, ...] = ()
    stop_after_halt_s: float = 0.5     # end the run this long after the kart stands still
    render: bool = True                # False: 8x8 grey frames (for a scripted perception)
    kart: KartParams = field(default_factory=KartParams)  # indoor tracks: KartParams() means
    #                                    lanefollow.sim.RC_CAR (the small car)


def resolved_options(opts: SimOptions) -> SimOptions:
    """``opts`` with the track's defaults filled in: the image size, and on indoor tracks the
    small RC car (``RC_CAR``) for the default kart."""
    indoor = is_indoor(opts.track)
    w, h = (160, 120) if indoor else (848, 480)
    out = replace(opts, width=opts.width or w, height=opts.height or h)
    if indoor and opts.kart == KartParams():
        out = replace(out, kart=RC_CAR)
    return out


def _lane_setup(opts: SimOptions, lane_cfg: LaneConfig | None) -> LaneConfig:
    base = lane_cfg or load_config("auto" if is_indoor(opts.track) else "kart")
    cfg = replace(base, width=opts.width, height=opts.height)
    if opts.steer_method is None:
        return cfg
    # a named steer method is the user's: under ``auto`` it wins over the chosen profile's
    return with_overrides(cfg, {"steer_method": opts.steer_method})


def make_rig(opts: SimOptions) -> Any:
    """The rendered rig of a run: :class:`vo.sim.live.LiveRig` over the synthetic world, or
    :class:`vo.sim.indoor_live.IndoorLiveRig` on an ``indoor:`` track."""
    ws = opts.seed if opts.world_seed is None else opts.world_seed
    if is_indoor(opts.track):
        from vo.sim.indoor_live import IndoorLiveRig

        return IndoorLiveRig(opts.track, ws, opts.nuisances, width=opts.width,
                             height=opts.height, fps=opts.fps, frame_seed=opts.seed)
    from vo.sim.live import LiveRig

    return LiveRig(opts.track, ws, opts.nuisances, width=opts.width, height=opts.height,
                   fps=opts.fps, frame_seed=opts.seed)


class _Truth:
    """Ground truth of the kart's pose against the ego lane."""

    def __init__(self, track: Any, sigma: int, lane: int, p: KartParams) -> None:
        self.track, self.sigma, self.lane, self.p = track, sigma, lane, p

    def lateral(self, x: float, y: float, yaw: float) -> tuple[float, float, float, float]:
        """(offset m + = right, heading error rad + = right, lane curvature + = bends right, s)."""
        tr = self.track
        s, d = tr.nearest_s(np.array([[x, y]]))
        s, d = float(s[0]), float(d[0])
        dc = float(tr.lane_centre_d(s, self.lane))
        off = self.sigma * (dc - d)
        lane_heading = float(tr.heading_at(s)) + (math.pi if self.sigma < 0 else 0.0)
        err = math.atan2(math.sin(lane_heading - yaw), math.cos(lane_heading - yaw))
        k = float(tr.curvature_at(s))
        k_lane = -self.sigma * k / max(1 - k * dc, 1e-3)
        return off, err, k_lane, s

    def tyres_over(self, x: float, y: float, yaw: float) -> bool:
        """A tyre touches a boundary line (its outer edge past the paint's inner edge)."""
        p, tr = self.p, self.track
        c, s_ = math.cos(yaw), math.sin(yaw)
        pts = []
        for ax in (0.0, p.wheelbase_m):
            for side in (1.0, -1.0):
                bx, by = ax, side * p.half_track_m
                pts.append((x + c * bx - s_ * by, y + s_ * bx + c * by))
        s, d = tr.nearest_s(np.array(pts))
        dc = tr.lane_centre_d(s, self.lane)
        half = tr.lane_width_at(s) / 2 - tr.line_width / 2
        return bool(np.any(np.abs(d - dc) + p.tyre_width_m / 2 > half))


class _Blind:
    """The rig's cameras and track without the rendered world (``render=False`` runs)."""

    def __init__(self, opts: SimOptions) -> None:
        if is_indoor(opts.track):
            from vo.sim.indoor_live import indoor_rig, indoor_scene, indoor_track, parse_indoor

            style, seed = parse_indoor(opts.track, opts.seed)
            scene = indoor_scene(style, seed, opts.width or 160, opts.height or 120)
            self.track = indoor_track(scene)
            self.rig = indoor_rig(scene)
        else:
            from vo.sim.rig import make_rig
            from vo.sim.track import load_track

            self.track = load_track(opts.track)
            self.rig = make_rig("kart", ("centre", "left", "right"), opts.width, opts.height)
        self.names = [c.name for c in self.rig]

    def camera(self, name: str) -> Any:
        return next(c.camera for c in self.rig if c.name == name)

    def pose(self, x: float, y: float, yaw: float, tick: int) -> None:
        return None


def rig_cameras(opts: SimOptions) -> list[CameraSpec]:
    """The camera specs (centre, left, right) of the rig a run of ``opts`` drives with, without
    rendering the world: what a recorder of the run lists as its cameras."""
    return list(_Blind(resolved_options(opts)).rig)


def start_state(track: Any, opts: SimOptions) -> KartState:
    sigma = 1 if opts.direction == "ccw" else -1
    s0 = opts.start_s
    dc = float(track.lane_centre_d(s0, track.ego_lane))
    xy = track.point(np.array([s0]), np.array([dc - sigma * opts.start_offset_m]))[0]
    lane_heading = float(track.heading_at(s0)) + (math.pi if sigma < 0 else 0.0)
    return KartState(float(xy[0]), float(xy[1]), lane_heading - math.radians(
        opts.start_heading_deg))


def run_closed_loop(opts: SimOptions, drive_cfg: DriveConfig | None = None,
                    lane_cfg: LaneConfig | None = None, show_progress: bool = False,
                    rig: Any = None, perception: Any = None,
                    recorder: Any = None) -> SimResult:
    """One closed-loop run; see the module docstring. ``rig`` (a :class:`vo.sim.live.LiveRig`)
    may be passed to reuse its precomputed world between runs; ``perception`` (a callable
    ``(centre, left, right) -> decision``) replaces the lane pipeline (controller tests);
    ``recorder`` (a started :class:`lanefollow.record.Recorder`) records every tick."""
    from lanefollow.pipeline import LanePipeline

    opts = resolved_options(opts)
    if opts.direction not in ("ccw", "cw"):
        raise LaneError(f"direction must be ccw or cw, got {opts.direction!r}")
    if opts.steer_method not in ("intercept", "vanishing", None):
        raise LaneError(f"steer method must be intercept or vanishing, got {opts.steer_method!r}")
    dcfg = drive_cfg or DriveConfig(rate_hz=opts.fps)
    lcfg = _lane_setup(opts, lane_cfg)
    if rig is None and not opts.render:
        rig = _Blind(opts)
    elif rig is None:
        rig = make_rig(opts)
    track = rig.track
    sigma = 1 if opts.direction == "ccw" else -1
    truth = _Truth(track, sigma, track.ego_lane, opts.kart)
    lap_len = track.length

    def inward(x: float, y: float) -> tuple[float, float]:
        s, _ = track.nearest_s(np.array([[x, y]]))
        th = float(track.heading_at(s[0]))
        return -math.sin(th), math.cos(th)   # +d: towards lane 1, the inside of the oval

    kart = KartModel(opts.kart, start_state(track, opts), inward)
    chan = f"kartvo-sim-{next(_IDS)}-{id(opts)}"
    ctrl_bus = FaultyBus(open_bus(f"virtual:{chan}"))
    ecu_bus, mon_bus, remote_bus = (open_bus(f"virtual:{chan}") for _ in range(3))
    ecu = SimEcu(ecu_bus, kart, opts.kart.actuation_delay_s)
    monitor = CanLink(mon_bus, KartCodec())
    remote = CanLink(remote_bus, KartCodec())
    link = CanLink(ctrl_bus, KartCodec())

    t_now = [0.0]

    def clock() -> float:
        return t_now[0]

    images: dict[str, np.ndarray | None] = {}
    blank = np.full((8, 8, 3), 128, np.uint8)
    faults = list(opts.faults)

    def source(name: str):
        def read() -> np.ndarray | None:
            if any(f.kind == "stall" and f.camera == name and f.active(t_now[0]) for f in faults):
                return None
            return images.get(name)
        return read

    grabbers = {n: Grabber(n, source(n), clock) for n in rig.names}
    own = None if perception is not None else LanePipeline(lcfg, rig.camera("centre"))
    pipe = perception or own.decide  # type: ignore[union-attr]

    def decide(c: Any, left: Any, right: Any) -> Any:
        if any(f.kind == "perception" and f.active(t_now[0]) for f in faults):
            raise RuntimeError("simulated perception failure")
        return pipe(c, left, right)

    ctl = Controller(decide, grabbers, link, dcfg, clock,
                     record=None if recorder is None else recorder.queue,
                     lane_width_cm=lcfg.lane_width_cm)
    cruise = opts.kart.speed_per_throttle * lcfg.throttle_turn
    max_time = opts.max_time_s or (opts.laps * lap_len / max(cruise, 0.3) * 1.5 + 5.0)

    bus_log: list[tuple[float, str, dict[str, float]]] = []

    def watch() -> None:
        for name, sig in monitor.poll():
            bus_log.append((t_now[0], name, sig))

    # periodic schedules in integer microseconds
    us = 1_000_000
    sched = {"ecu": (0, us // 100), "frame": (0, None), "wd": (0, round(us / dcfg.watchdog_hz))}
    k_frame = 0
    nxt = {"ecu": 0, "frame": 0, "wd": 0}
    fault_edges = sorted({round(f.t * us) for f in faults}
                         | {round((f.t + f.duration) * us) for f in faults
                            if math.isfinite(f.duration)})
    engage_us = round(opts.engage_at_s * us)
    engaged_once = False
    truth_rows: list[tuple[float, ...]] = []
    ecu_rows: list[tuple[float, float, float]] = []
    progress_s = 0.0
    s_prev = None
    lap_time = math.nan
    laps_done = 0
    stopped_since: float | None = None
    estop_sent = False
    off_now = False
    off_events = 0
    w0 = time.perf_counter()
    t_prev_us = 0
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=int(max_time), desc="closed loop", unit="sim s", disable=None,
                   leave=False)
    try:
        while True:
            t_us = min(nxt.values())
            for e in fault_edges:
                if t_prev_us < e <= t_us:
                    t_us = e
                    break
            if t_prev_us < engage_us <= t_us:
                t_us = engage_us
            kart.step((t_us - t_prev_us) / us)
            t_prev_us = t_us
            t = t_us / us
            t_now[0] = t
            ctrl_bus.dead = any(f.kind == "deadbus" and f.active(t) for f in faults)
            ecu.heartbeat_alive = not any(f.kind == "heartbeat" and f.active(t) for f in faults)
            if not estop_sent and any(f.kind == "estop" and f.active(t) for f in faults):
                estop_sent = True
                fid_data = remote.codec.encode("ESTOP", {"ESTOP": 1, "SOURCE": 1})
                remote.send([fid_data])
                bus_log.append((t, "ESTOP", {"ESTOP": 1.0, "SOURCE": 1.0}))
            if t_us == engage_us and not engaged_once:
                engaged_once = True
                ctl.engage("operator engage (simulation start)")
            if nxt["ecu"] == t_us:
                ecu.step(t)
                ecu_rows.append((t, kart.throttle, kart.brake))
                watch()
                nxt["ecu"] += sched["ecu"][1]
            if nxt["frame"] == t_us:
                st = kart.s
                body = rig.pose(st.x, st.y, st.yaw, k_frame)
                for n in rig.names:
                    img = rig.render(n, body, k_frame) if opts.render else blank
                    if n == "centre" and any(f.kind == "blind" and f.active(t) for f in faults):
                        img = np.full_like(img, 255)  # sun glare blinds the camera
                    images[n] = img
                for g in grabbers.values():
                    g.run()
                rec = ctl.tick()
                watch()
                off, err, k_lane, s = truth.lateral(st.x, st.y, st.yaw)
                over = truth.tyres_over(st.x, st.y, st.yaw)
                if over and not off_now:
                    off_events += 1
                off_now = over
                if s_prev is not None:
                    ds = (s - s_prev + lap_len / 2) % lap_len - lap_len / 2
                    progress_s += sigma * ds
                s_prev = s
                if progress_s >= (laps_done + 1) * lap_len:
                    laps_done += 1
                    if laps_done == 1:
                        lap_time = t - opts.engage_at_s
                truth_rows.append((t, off, err, k_lane, st.v, st.x, st.y, st.yaw, float(over),
                                   rec.steer, rec.throttle, rec.brake, rec.latency_ms,
                                   rec.compute_ms, float(rec.new_frame)))
                k_frame += 1  # (truth_rows' columns: simreport.TICK_COLUMNS)
                nxt["frame"] = round(k_frame * us / opts.fps)
                if bar is not None and k_frame % round(opts.fps) == 0:
                    bar.update(1)
            if nxt["wd"] == t_us:
                ctl.watchdog()
                watch()
                nxt["wd"] += sched["wd"][1]
            if progress_s >= opts.laps * lap_len or t >= max_time:
                break
            if ctl.state != ENGAGED and engaged_once and kart.s.v <= 1e-3:
                stopped_since = t if stopped_since is None else stopped_since
                if t - stopped_since >= opts.stop_after_halt_s:
                    break
            else:
                stopped_since = None
    finally:
        if bar is not None:
            bar.close()
        for lk in (link, monitor, remote, ecu.link):
            lk.close()
        if own is not None:
            own.close()  # its side-camera worker thread
        ctl.pacer.release()  # the objects frozen by the garbage-collector pacer
    wall = time.perf_counter() - w0
    res = build_result(opts, dcfg, own.cfg if own is not None else lcfg, ctl, truth_rows,
                       ecu_rows, bus_log, ecu.events, off_events, laps_done, lap_time, wall, link)
    ad = own.adaptation() if own is not None else None
    res.report["lane_adaptation"] = None if ad is None else ad.to_json()  # type: ignore[attr-defined]
    return res

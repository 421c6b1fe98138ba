"""CAN to the kart: the bus from a spec string, frames encoded and decoded with ``kart.dbc``.

Bus specs: ``virtual:NAME`` (python-can's in-process bus: tests and simulation),
``socketcan:can0``, ``slcan:/dev/ttyACM0``, ``pcan:PCAN_USBBUS1``, … (``INTERFACE:CHANNEL``,
any python-can interface), optionally followed by ``@BITRATE`` (``slcan:/dev/ttyACM0@500000``).

:class:`KartCodec` turns a command set into frames and frames into ``(name, signals)``; frames
with an id the DBC does not know, or that do not decode (wrong length, bad heartbeat checksum),
are ignored and counted in :class:`CanStats`.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from lanefollow import LaneError

log = logging.getLogger(__name__)

DBC_PATH = Path(__file__).resolve().with_name("kart.dbc")

# controller state on CTRL_HEARTBEAT.STATE and ECU modes (VAL_ tables of kart.dbc)
STATE_CODES = {"disengaged": 0, "engaged": 1, "halted": 2}
ECU_MODES = {0: "manual", 1: "auto", 2: "fault", 3: "estop"}
CHECKSUMMED = ("CTRL_HEARTBEAT", "ECU_HEARTBEAT")

_SPEC = re.compile(r"^(?P<iface>[a-z0-9_]+):(?P<chan>[^@]+?)(?:@(?P<bitrate>\d+))?$")


class BusError(LaneError):
    """The CAN bus failed (open, send or receive)."""


@dataclass(frozen=True)
class BusSpec:
    interface: str
    channel: str
    bitrate: int | None = None

    def __str__(self) -> str:
        b = f"@{self.bitrate}" if self.bitrate else ""
        return f"{self.interface}:{self.channel}{b}"


def parse_bus_spec(spec: str) -> BusSpec:
    """``INTERFACE:CHANNEL[@BITRATE]`` -> :class:`BusSpec`; LaneError naming the problem."""
    m = _SPEC.match(spec.strip()) if isinstance(spec, str) else None
    if m is None:
        raise LaneError(f"bad CAN bus spec {spec!r}: expected INTERFACE:CHANNEL[@BITRATE], e.g. "
                        "virtual:sim, socketcan:can0, slcan:/dev/ttyACM0@500000, "
                        "pcan:PCAN_USBBUS1")
    b = m.group("bitrate")
    bitrate = int(b) if b else None
    if bitrate is not None and not 10_000 <= bitrate <= 8_000_000:
        raise LaneError(f"bad CAN bitrate {bitrate} in {spec!r} (10000..8000000)")
    return BusSpec(m.group("iface"), m.group("chan").strip(), bitrate)


def open_bus(spec: str | BusSpec) -> Any:
    """A python-can bus for ``spec``; BusError (one line, no traceback) if it cannot open."""
    import can

    s = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    kw: dict[str, Any] = {"interface": s.interface, "channel": s.channel}
    if s.bitrate:
        kw["bitrate"] = s.bitrate
    if s.interface == "virtual":
        kw["receive_own_messages"] = False
    try:
        return can.Bus(**kw)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise BusError(f"cannot open CAN bus {s}: {e.__class__.__name__}: {e}") from None


@lru_cache(maxsize=4)
def load_dbc(path: str | None = None) -> Any:
    import cantools

    p = Path(path) if path else DBC_PATH
    try:
        return cantools.database.load_file(str(p))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as e:
        raise LaneError(f"cannot load the DBC: {e}", p) from None


def checksum(frame_id: int, data: bytes) -> int:
    """0xFF minus the low byte of the sum of the id bytes and all data bytes but the last."""
    s = (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF) + sum(data[:-1])
    return 0xFF - (s & 0xFF)


@dataclass
class CanStats:
    sent: int = 0
    received: int = 0
    unknown: int = 0          # id not in the DBC
    malformed: int = 0        # known id that does not decode (length, checksum)
    counter_jumps: int = 0    # heartbeat rolling counter skipped a value
    send_errors: int = 0
    by_name: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "received": self.received, "unknown": self.unknown,
                "malformed": self.malformed, "counter_jumps": self.counter_jumps,
                "send_errors": self.send_errors, "by_name": dict(self.by_name)}


@dataclass(frozen=True)
class Actuation:
    """One command set for the ECU: throttle and brake ratios, wheel angle (rad, + = right) and
    its rate limit, ENABLE (the controller drives) and CLEAR_OVERRIDE."""

    throttle: float
    brake: float
    steer_rad: float
    rate_rad_s: float
    enable: bool
    clear_override: bool = False


def _clamp(v: float, lo: float, hi: float) -> float:
    if not math.isfinite(v):
        return lo if lo <= 0.0 <= hi else lo
    return max(lo, min(hi, v))


class KartCodec:
    """Encodes and decodes the frames of ``kart.dbc`` (with heartbeat counter and checksum)."""

    def __init__(self, dbc: str | None = None) -> None:
        self.db = load_dbc(dbc)
        self.stats = CanStats()
        self._tx_counter: dict[str, int] = {}
        self._rx_counter: dict[str, int] = {}
        self._ids = {m.frame_id: m for m in self.db.messages}

    def encode(self, name: str, signals: dict[str, float]) -> tuple[int, bytes]:
        m = self.db.get_message_by_name(name)
        data = bytearray(m.encode(signals, strict=True))
        if name in CHECKSUMMED:
            data[-1] = checksum(m.frame_id, bytes(data))
        return m.frame_id, bytes(data)

    def heartbeat(self, name: str, field_name: str, value: int) -> tuple[int, bytes]:
        c = self._tx_counter.get(name, -1) + 1 & 0xF
        self._tx_counter[name] = c
        return self.encode(name, {"COUNTER": c, field_name: int(value), "CHECKSUM": 0})

    def actuation(self, a: Actuation) -> list[tuple[int, bytes]]:
        """ACCEL_CMD, BRAKE_CMD, STEER_CMD for one command set (values clamped to the DBC)."""
        en, clr = int(bool(a.enable)), int(bool(a.clear_override))
        return [
            self.encode("ACCEL_CMD", {"ENABLE": en, "CLEAR_OVERRIDE": clr,
                                      "ACCEL_CMD": round(_clamp(a.throttle, 0.0, 1.0), 3)}),
            self.encode("BRAKE_CMD", {"ENABLE": en, "CLEAR_OVERRIDE": clr,
                                      "BRAKE_CMD": round(_clamp(a.brake, 0.0, 1.0), 3)}),
            self.encode("STEER_CMD", {"ENABLE": en, "CLEAR_OVERRIDE": clr,
                                      "STEER_CMD": round(_clamp(a.steer_rad, -1.0, 1.0), 4),
                                      "ROTATION_RATE": round(_clamp(a.rate_rad_s, 0.0, 20.0), 3)}),
        ]

    def decode(self, frame_id: int, data: bytes) -> tuple[str, dict[str, float]] | None:
        """(message name, signals) or None for an unknown or malformed frame (counted)."""
        self.stats.received += 1
        m = self._ids.get(int(frame_id))
        if m is None:
            self.stats.unknown += 1
            return None
        data = bytes(data)
        if len(data) != m.length:
            self.stats.malformed += 1
            return None
        try:
            sig = m.decode(data, decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for bad payloads
            self.stats.malformed += 1
            return None
        if m.name in CHECKSUMMED:
            if data[-1] != checksum(m.frame_id, data):
                self.stats.malformed += 1
                return None
            c = int(sig["COUNTER"])
            last = self._rx_counter.get(m.name)
            if last is not None and c != (last + 1) & 0xF:
                self.stats.counter_jumps += 1
            self._rx_counter[m.name] = c
        self.stats.by_name[m.name] = self.stats.by_name.get(m.name, 0) + 1
        return m.name, {k: float(v) for k, v in sig.items()}


class CanLink:
    """A bus plus a codec: send frames (bus errors raise :class:`BusError` and are counted),
    read every pending frame without blocking."""

    def __init__(self, bus: Any, codec: KartCodec | None = None) -> None:
        self.bus = bus
        self.codec = codec or KartCodec()

    @property
    def stats(self) -> CanStats:
        return self.codec.stats

    def send(self, frames: list[tuple[int, bytes]]) -> None:
        import can

        for fid, data in frames:
            try:
                self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            except (can.CanError, OSError) as e:
                self.codec.stats.send_errors += 1
                raise BusError(f"CAN send failed: {e.__class__.__name__}: {e}") from None
            self.codec.stats.sent += 1

    def poll(self, limit: int = 1000) -> list[tuple[str, dict[str, float]]]:
        import can

        out = []
        for _ in range(limit):
            try:
                msg = self.bus.recv(timeout=0.0)
            except (can.CanError, OSError) as e:
                raise BusError(f"CAN receive failed: {e.__class__.__name__}: {e}") from None
            if msg is None:
                break
            if msg.is_error_frame or msg.is_remote_frame:
                self.codec.stats.received += 1
                self.codec.stats.malformed += 1
                continue
            d = self.codec.decode(msg.arbitration_id, bytes(msg.data))
            if d is not None:
                out.append(d)
        return out

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a broken bus must not raise
            log.debug("bus shutdown failed", exc_info=True)


def describe(name: str, sig: dict[str, float]) -> str:
    """One line for ``kartvo can monitor``."""
    parts = []
    for k, v in sig.items():
        if k == "MODE":
            parts.append(f"MODE={ECU_MODES.get(int(v), int(v))}")
        elif k == "STATE":
            inv = {c: n for n, c in STATE_CODES.items()}
            parts.append(f"STATE={inv.get(int(v), int(v))}")
        elif float(v).is_integer():
            parts.append(f"{k}={int(v)}")
        else:
            parts.append(f"{k}={v:.4f}")
    return f"{name:<15} " + " ".join(parts)

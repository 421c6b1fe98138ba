"""CAN: bus specs, the DBC, encoding/decoding, malformed and unknown frames."""

from __future__ import annotations

import itertools

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lanefollow import LaneError
from lanefollow.can import (
    Actuation,
    BusError,
    CanLink,
    KartCodec,
    checksum,
    describe,
    load_dbc,
    open_bus,
    parse_bus_spec,
)

_N = itertools.count()


def _chan() -> str:
    return f"test-can-{next(_N)}"


def test_dbc_has_the_pacmod_like_frames() -> None:
    db = load_dbc()
    sig = {m.name: {s.name for s in m.signals} for m in db.messages}
    for cmd, value in (("ACCEL_CMD", "ACCEL_CMD"), ("BRAKE_CMD", "BRAKE_CMD"),
                       ("STEER_CMD", "STEER_CMD")):
        assert {"ENABLE", "CLEAR_OVERRIDE", value} <= sig[cmd]
    assert "ROTATION_RATE" in sig["STEER_CMD"]
    for rpt in ("ACCEL_RPT", "BRAKE_RPT", "STEER_RPT"):
        assert {"ENABLED", "OVERRIDE_ACTIVE", "FAULT", "COMMANDED", "OUTPUT"} <= sig[rpt]
    assert {"ENABLED", "OVERRIDE_ACTIVE", "FAULT_ACTIVE"} <= sig["GLOBAL_RPT"]
    assert {"COUNTER", "CHECKSUM"} <= sig["ECU_HEARTBEAT"]
    assert {"COUNTER", "CHECKSUM"} <= sig["CTRL_HEARTBEAT"]
    assert {"ESTOP"} <= sig["ESTOP"]
    assert {"MODE", "STEER_MEASURED", "SPEED"} <= sig["ECU_FEEDBACK"]
    ranges = {s.name: (s.minimum, s.maximum) for s in db.get_message_by_name("ACCEL_CMD").signals}
    assert ranges["ACCEL_CMD"] == (0, 1)


@pytest.mark.parametrize("spec,iface,chan,rate", [
    ("virtual:sim", "virtual", "sim", None),
    ("socketcan:can0", "socketcan", "can0", None),
    ("slcan:/dev/ttyACM0@500000", "slcan", "/dev/ttyACM0", 500000),
    ("pcan:PCAN_USBBUS1@250000", "pcan", "PCAN_USBBUS1", 250000),
])
def test_bus_specs(spec: str, iface: str, chan: str, rate: int | None) -> None:
    s = parse_bus_spec(spec)
    assert (s.interface, s.channel, s.bitrate) == (iface, chan, rate)
    assert parse_bus_spec(str(s)) == s


@pytest.mark.parametrize("bad", ["", "can0", "socketcan:", ":can0", "Socket CAN:x",
                                 "slcan:/dev/x@12", "virtual:a@notanumber"])
def test_bad_bus_specs_raise_lane_error(bad: str) -> None:
    with pytest.raises(LaneError):
        parse_bus_spec(bad)


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=30))
def test_bus_spec_parser_never_crashes(text: str) -> None:
    try:
        s = parse_bus_spec(text)
    except LaneError:
        return
    assert s.interface and s.channel


def test_unknown_interface_is_a_one_line_bus_error() -> None:
    with pytest.raises(BusError) as e:
        open_bus("nosuchiface:x")
    assert "\n" not in str(e.value)


@settings(max_examples=80, deadline=None)
@given(st.floats(-0.2, 1.2), st.floats(-0.2, 1.2), st.floats(-1.5, 1.5), st.floats(0, 25),
       st.booleans(), st.booleans())
def test_actuation_round_trip(thr: float, brk: float, steer: float, rate: float, en: bool,
                              clr: bool) -> None:
    c = KartCodec()
    frames = c.actuation(Actuation(thr, brk, steer, rate, en, clr))
    out = {}
    for fid, data in frames:
        name, sig = c.decode(fid, data)
        out[name] = sig
        assert sig["ENABLE"] == float(en) and sig["CLEAR_OVERRIDE"] == float(clr)
    assert abs(out["ACCEL_CMD"]["ACCEL_CMD"] - min(max(thr, 0), 1)) <= 0.0011
    assert abs(out["BRAKE_CMD"]["BRAKE_CMD"] - min(max(brk, 0), 1)) <= 0.0011
    assert abs(out["STEER_CMD"]["STEER_CMD"] - min(max(steer, -1), 1)) <= 0.00011
    assert abs(out["STEER_CMD"]["ROTATION_RATE"] - min(rate, 20)) <= 0.0011
    assert c.stats.malformed == 0 and c.stats.unknown == 0


def test_heartbeat_counter_and_checksum() -> None:
    tx, rx = KartCodec(), KartCodec()
    counters = []
    for _ in range(20):
        fid, data = tx.heartbeat("ECU_HEARTBEAT", "MODE", 1)
        assert data[-1] == checksum(fid, data)
        name, sig = rx.decode(fid, data)
        counters.append(int(sig["COUNTER"]))
    assert counters == [i % 16 for i in range(20)]
    assert rx.stats.counter_jumps == 0
    tx.heartbeat("ECU_HEARTBEAT", "MODE", 1)           # one lost on the way
    rx.decode(*tx.heartbeat("ECU_HEARTBEAT", "MODE", 1))
    assert rx.stats.counter_jumps == 1


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1), st.integers(0, 7), st.integers(1, 255))
def test_corrupted_heartbeat_is_ignored_and_counted(byte: int, bit: int, _: int) -> None:
    c = KartCodec()
    fid, data = c.heartbeat("CTRL_HEARTBEAT", "STATE", 1)
    bad = bytearray(data)
    bad[byte] ^= 1 << bit
    assert c.decode(fid, bytes(bad)) is None
    assert c.stats.malformed == 1


def test_unknown_and_malformed_frames_are_counted_over_a_virtual_bus() -> None:
    ch = _chan()
    a, b = open_bus(f"virtual:{ch}"), open_bus(f"virtual:{ch}")
    link = CanLink(b)
    try:
        c = KartCodec()
        fid, data = c.encode("ECU_FEEDBACK", {"MODE": 1, "STEER_MEASURED": -0.1, "SPEED": 2.0})
        for m in (can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False),
                  can.Message(arbitration_id=fid, data=data[:2], is_extended_id=False),
                  can.Message(arbitration_id=fid, data=data, is_extended_id=False),
                  can.Message(arbitration_id=0x100, is_error_frame=True)):
            a.send(m)
        got = link.poll()
        assert [n for n, _ in got] == ["ECU_FEEDBACK"]
        assert got[0][1]["SPEED"] == pytest.approx(2.0)
        assert link.stats.unknown == 1 and link.stats.malformed == 2
        assert link.stats.received == 4
        line = describe(*got[0])
        assert "MODE=auto" in line and "SPEED=2" in line
    finally:
        a.shutdown()
        link.close()

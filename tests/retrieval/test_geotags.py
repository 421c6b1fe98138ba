"""Geotag CSV reader: the column variants of issue 10, garbled rows named, fuzzing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval import RetrievalError
from retrieval.geotags import match_frames, parse_geotags


def test_kart_recording_layout_read_as_is() -> None:
    g = parse_geotags("index,timestamp,x,y,z,lat,lon,yaw_deg\n"
                      "0,0.0,1.0,2.0,0.0,52.0,6.8,90\n1,0.1,1.5,2.0,0.0,52.0,6.8,91\n")
    assert g.key_kind == "frame" and list(g.key) == [0, 1]
    np.testing.assert_allclose(g.xyz[1], [1.5, 2.0, 0.0])          # x,y,z win over lat/lon
    assert g.yaw is not None and g.yaw[0] == pytest.approx(math.pi / 2)
    assert g.geo_origin is None and not g.skipped


def test_latlon_to_local_metres() -> None:
    # 0.001 deg of latitude = 111.32 m on the WGS84 equatorial sphere used here
    g = parse_geotags("timestamp,lat,lon,alt\n10.0,52.0,6.0,3\n11.0,52.001,6.0,4\n"
                      "12.0,52.0,6.001,5\n")
    assert g.key_kind == "timestamp" and g.geo_origin == (52.0, 6.0)
    np.testing.assert_allclose(g.xyz[1], [0.0, 111.3195, 4.0], atol=1e-3)
    np.testing.assert_allclose(g.xyz[2, 0], 111.3195 * math.cos(math.radians(52)), atol=1e-3)


def test_quaternion_orientation_and_frame_column() -> None:
    g = parse_geotags("frame,x,y,z,qx,qy,qz,qw\n5,0,0,0,0,0,0,1.5\n")
    np.testing.assert_allclose(g.quat[0], [0, 0, 0, 1])            # normalised
    assert g.yaw is None and list(g.key) == [5]


def test_garbled_rows_are_named_and_skipped() -> None:
    g = parse_geotags("index,x,y,z\n0,1,2,3\n1,abc,2,3\n2,1,2\n3,nan,0,0\n4,1,1,1\n0,9,9,9\n"
                      "5,1,1,1\n6,1,1,1\n")
    assert list(g.key) == [0, 4, 5, 6]
    lines = [ln for ln, _ in g.skipped]
    assert lines == [3, 4, 5, 7]
    assert "repeated" in g.skipped[-1][1] and "fields" in g.skipped[1][1]


@pytest.mark.parametrize("text,msg", [
    ("", "empty"),
    ("a,b,c\n1,2,3\n", "no frame, index or timestamp"),
    ("index,u,v\n1,2,3\n", "neither x,y,z nor lat,lon"),
    ("index,x,y,z\n", "no usable rows"),
    ("index,x,y,z\nq,1,1,1\nr,1,1,1\n0,1,1,1\n", "mostly garbled"),
    ("index,lat,lon\n0,95,1\n", "no usable rows"),
])
def test_refused_files(text: str, msg: str) -> None:
    with pytest.raises(RetrievalError, match=msg):
        parse_geotags(text)


def test_match_by_index_and_timestamp() -> None:
    g = parse_geotags("index,x,y,z\n2,0,0,0\n4,1,0,0\n")
    assert list(match_frames(g, np.array([1, 2, 3, 4]), np.zeros(4))) == [-1, 0, -1, 1]
    t = parse_geotags("timestamp,x,y,z\n1.00,0,0,0\n2.00,1,0,0\n")
    assert list(match_frames(t, np.arange(4), np.array([0.5, 1.01, 1.5, 1.99]))) == \
        [-1, 0, -1, 1]


@settings(max_examples=150, deadline=None)
@given(st.text(alphabet="index,timestamp,xyzlatonqw_deg0123456789.-e\n ", max_size=300))
def test_fuzz_never_crashes(text: str) -> None:
    try:
        g = parse_geotags(text)
    except RetrievalError:
        return
    assert len(g.key) == len(g.xyz) and np.isfinite(g.xyz).all()

"""Track data and geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vo.errors import VOError
from vo.sim.track import load_track, track_names


def test_tracks_listed_and_closed():
    assert {"utrack", "circuit"} <= set(track_names())
    for name in ("utrack", "circuit"):
        t = load_track(name)
        step = np.linalg.norm(np.diff(np.vstack((t.xy, t.xy[:1])), axis=0), axis=1)
        assert step.max() < 1.5 * t.ds  # closed, uniformly sampled
        assert t.lanes >= 2


def test_utrack_geometry():
    t = load_track("utrack")
    spec = t.spec
    r = spec["inner_radius_m"] + spec["lanes"] * spec["lane_width_m"] / 2
    assert t.length == pytest.approx(2 * spec["straight_m"] + 2 * np.pi * r, rel=1e-3)
    # semicircle curvature 1/r, straights 0, total turn one full circle
    assert t.curvature.max() == pytest.approx(1 / r, rel=0.02)
    assert np.isclose(t._turn, 2 * np.pi)
    assert np.allclose(t.width, spec["lanes"] * spec["lane_width_m"])


def test_circuit_bends_both_ways_and_varying_width():
    t = load_track("circuit")
    assert t.curvature.min() < -0.1 and t.curvature.max() > 0.1
    assert t.width.max() - t.width.min() > 0.3


def test_point_and_nearest_roundtrip():
    t = load_track("circuit")
    s = np.array([3.0, 40.0, 100.0])
    d = np.array([0.5, -0.7, 0.2])
    s2, d2 = t.nearest_s(t.point(s, d))
    assert np.allclose(s2, s, atol=0.02) and np.allclose(d2, d, atol=0.01)


def test_unknown_and_bad_track(tmp_path):
    with pytest.raises(VOError, match="unknown track"):
        load_track("no-such-track")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad", "kind": "spline", "points": [[0, 0, 1]]}))
    with pytest.raises(VOError, match="points"):
        load_track(str(bad))
    bad.write_text("{nope")
    with pytest.raises(VOError):
        load_track(str(bad))

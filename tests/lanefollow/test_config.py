from __future__ import annotations

import pytest

from lanefollow import LaneError
from lanefollow.config import LaneConfig, load_config, parse_set, preset_names


def test_presets_load_and_differ():
    names = preset_names()
    assert {"kart", "gokart", "road", "tape"} <= set(names)
    cfgs = {n: load_config(n) for n in names}
    assert cfgs["kart"].camera_height_cm == 19.0 and cfgs["kart"].lane_width_cm == 120.0
    assert (cfgs["kart"].width, cfgs["kart"].height) == (848, 480)
    assert cfgs["gokart"].camera_height_cm == 60.0
    assert cfgs["tape"].channel == "red_minus_blue" and cfgs["tape"].width == 160
    assert cfgs["road"].channel == "white_yellow"


def test_kart_preset_equals_defaults():
    assert load_config("kart") == LaneConfig()


def test_overrides_and_errors(tmp_path):
    cfg = load_config("kart", **parse_set(["canny_low=10", "exclude=[[0, 0.9, 1, 1]]"]))
    assert cfg.canny_low == 10 and cfg.exclude == ((0.0, 0.9, 1.0, 1.0),)
    with pytest.raises(LaneError, match="unknown lane setting"):
        load_config("kart", bogus=1)
    with pytest.raises(LaneError, match="unknown preset"):
        load_config("nope")
    with pytest.raises(LaneError, match="channel"):
        LaneConfig(channel="purple")
    bad = tmp_path / "bad.toml"
    bad.write_text("[x]\nroi_top = 0.9\nroi_bottom = 0.5\n")
    with pytest.raises(LaneError, match="roi_top"):
        load_config(bad)

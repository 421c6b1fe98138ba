"""Property tests for the readers the corpus covers by example: whatever the bytes, a reader
either returns something usable or raises the package's error (a KartvoError) naming the file;
never another exception (which would reach the user as a traceback).

Trajectory and calibration parsers are fuzzed in tests/vo/test_parsers_fuzz.py; these are the
lane labels, kart recordings, donkeycar tubs and image files.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lanefollow.files import read_labels
from tests.badinput import builders as b
from vo.errors import KartvoError
from vo.sources import open_source
from vo.sources.imageio import decode_image

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 200) | st.floats(allow_nan=True)
    | st.text(max_size=12) | st.sampled_from(["imgs/000000.png", "kartvo-lane-labels/1"]),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(
        st.sampled_from(["format", "images", "negatives", "file", "left", "right", "width",
                         "fps", "cameras"]) | st.text(max_size=5), inner, max_size=5),
    max_leaves=20)


def _tmp() -> Path:
    return Path(tempfile.mkdtemp(prefix="kartvo-badinput-fuzz-"))


def _build(root: Path, files: dict) -> None:
    for rel, content in files.items():
        b.write(root, rel, content)


label_entries = st.fixed_dictionaries(
    {"file": st.one_of(st.just("imgs/000000.png"), st.text(max_size=8), st.integers())},
    optional={"left": json_values, "right": json_values})
label_files = st.fixed_dictionaries(
    {"format": st.just("kartvo-lane-labels/1")},
    optional={"images": st.lists(label_entries, max_size=4),
              "negatives": st.lists(json_values, max_size=3)})


@FUZZ
@given(st.one_of(json_values, label_files))
def test_lane_labels_reader(data):
    root = _tmp()
    try:
        _build(root, {"imgs/000000.png": b.png()})
        f = root / "labels.json"
        f.write_text(json.dumps(data), encoding="utf-8")
        try:
            entries, base = read_labels(f, check_files=True)
        except KartvoError as e:
            assert e.path == f
            return
        for e in entries:  # accepted: every entry is usable by detect and eval
            assert isinstance(e["file"], str) and (base / e["file"]).is_file()
            for side in ("left", "right"):
                v = e.get(side)
                assert v is None or (len(v) == 4 and np.isfinite(v).all())
    finally:
        shutil.rmtree(root, ignore_errors=True)


text_or_bytes = st.one_of(st.binary(max_size=200), st.text(max_size=200),
                          json_values.map(json.dumps))
csv_text = st.lists(st.lists(st.one_of(st.sampled_from(["0", "1", "0.5", "-1", "nan", "", "x"]),
                                       st.text(max_size=4)), max_size=6).map(",".join),
                    max_size=6).map(lambda rows: "index,timestamp,steer,throttle,brake\n"
                                    + "\n".join(rows))


def _open_and_iterate(path: Path, **kw) -> None:
    try:
        src = open_source(path, **kw)
        for _ in src:
            pass
        _ = src.groundtruth
    except KartvoError:
        pass


@FUZZ
@given(st.sampled_from(["recording.json", "controls.csv", "centre/intrinsics.json",
                        "groundtruth/centre_tum.txt"]),
       st.one_of(text_or_bytes, csv_text))
def test_kart_recording_reader(name, content):
    root = _tmp()
    try:
        _build(root, b.recording(**{name: content}))
        _open_and_iterate(root / "rec")
    finally:
        shutil.rmtree(root, ignore_errors=True)


catalog_lines = st.lists(st.one_of(
    json_values.map(json.dumps), st.text(max_size=30),
    st.fixed_dictionaries({"_index": st.one_of(st.integers(0, 5), json_values),
                           "_timestamp_ms": st.one_of(st.integers(0, 10 ** 6), json_values),
                           "cam/image_array": st.one_of(
                               st.sampled_from([f"{i}_cam_image_array_.jpg" for i in range(4)]),
                               json_values)},
                          optional={"user/angle": json_values}).map(json.dumps)),
    max_size=5).map("\n".join)


@FUZZ
@given(st.sampled_from(["manifest", "catalog"]), st.one_of(catalog_lines, text_or_bytes))
def test_donkeycar_tub_reader(which, content):
    root = _tmp()
    try:
        files = b.tub(**{which: content if isinstance(content, str) else ""})
        if isinstance(content, bytes):
            files[f"tub/{'manifest.json' if which == 'manifest' else 'catalog_0.catalog'}"] = \
                content
        _build(root, files)
        _open_and_iterate(root / "tub", source_type="donkeycar")
    finally:
        shutil.rmtree(root, ignore_errors=True)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2000), st.lists(st.tuples(st.integers(0, 1999), st.integers(0, 255)),
                                      max_size=8), st.sampled_from(["png", "jpg"]))
def test_image_decoder_never_raises(cut, flips, kind):
    data = bytearray(b.png(1) if kind == "png" else b.jpg(1))
    for pos, val in flips:
        if pos < len(data):
            data[pos] = val
    data = data[: max(cut, 0)] if cut < len(data) else data
    root = _tmp()
    try:
        f = root / f"x.{kind}"
        f.write_bytes(bytes(data))
        img, why = decode_image(f)
        assert (img is None) == bool(why)
        if img is not None:
            assert img.ndim in (2, 3) and min(img.shape[:2]) >= 8
    finally:
        shutil.rmtree(root, ignore_errors=True)

"""Detection on rendered kart recordings with ground truth (> 500 frames, shadows, glare, worn
lines, tyre marks, puddles, painted arrows, curves), and the demo stage on the quick recording.
The asserted figures are the measured ones with a small margin."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import evaluate, lateral_deviation_cm, load_labels
from lanefollow.files import iter_items, read_lateral
from lanefollow.steer import intercept_angle_steer, vanishing_point_steer


def _evaluate(rec: Path):
    cfg = load_config("auto")   # the default of every lane command (issue 13)
    det = LaneDetector(cfg)
    labels, _ = load_labels(rec / "groundtruth" / "lanes_centre.json")
    items, _, _ = iter_items(rec, "centre")
    dets, devs, steers = {}, [], []
    lat = read_lateral(rec)
    prev = None
    for it in items:
        b = det.detect(it.image, prev)  # a sequence: the previous frame's lines as a prior
        prev = b if b.count else None
        dets[it.key] = b.to_json()
        if b.count == 2 and lat is not None:
            ia, _ = intercept_angle_steer(b, 848, 480, cfg.s_max_deg)
            vp, _ = vanishing_point_steer(b, 848, 480, cfg.s_max_deg)
            steers.append((ia, vp, lat["lateral_offset_cm"][it.index]))
        dv = lateral_deviation_cm(b.left, b.right, 848, 480, 120.0)
        if dv is not None and lat is not None:
            straight = (abs(lat["curvature_1pm"][it.index]) < 1e-3
                        and abs(lat["heading_error_deg"][it.index]) < 1.0)
            devs.append((abs(dv - lat["lateral_offset_cm"][it.index]), straight))
    return evaluate(labels, dets), devs, steers


@pytest.fixture(scope="module")
def rendered(eval_recordings):
    return {r.name: _evaluate(r) for r in eval_recordings}


def test_intercept_steer_corrects_the_offset_vanishing_point_does_not(rendered):
    """The seed study's finding on rendered frames: the ccw lap has the kart alternating ~35 cm
    off the lane centre (heading along the lane between the changes)."""
    _, _, steers = rendered["lanefollow-eval-ccw-edge-default"]
    ia, vp, off = (np.array(v) for v in zip(*steers, strict=True))
    c_ia = np.corrcoef(ia, -off)[0, 1]
    c_vp = np.corrcoef(vp, -off)[0, 1]
    print(f"correlation with -offset over {len(off)} frames: intercept {c_ia:.3f}, "
          f"vanishing point {c_vp:.3f}")
    assert c_ia >= 0.95 and c_vp <= 0.3  # measured 0.988 and -0.17
    far = np.abs(off) >= 30
    assert np.mean(np.sign(ia[far]) == -np.sign(off[far])) >= 0.95


def test_rendered_detection_f1_mapd(rendered):
    results = [(r, d) for r, d, _ in rendered.values()]
    tp = sum(r.images.tp for r, _ in results)
    fp = sum(r.images.fp for r, _ in results)
    fn = sum(r.images.fn for r, _ in results)
    n = sum(len(r.per_image) for r, _ in results)
    mapd_all = [m for r, _ in results for s in ("left", "right") for m in r.mapd[s]]
    devs = [d for _, dv in results for d in dv]
    precision, recall = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
    f1 = 2 * precision * recall / (precision + recall)
    mapd = sum(mapd_all) / len(mapd_all)
    dev_mae = sum(d for d, _ in devs) / len(devs)
    straight = [d for d, s in devs if s]
    dev_straight = sum(straight) / len(straight)
    for r, _ in results:
        print(r.table())
    print(f"{n} frames: TP {tp} FP {fp} FN {fn}; F1 {f1:.4f}, MAPD {mapd:.3f} px, lateral "
          f"deviation MAE {dev_mae:.2f} cm over {len(devs)} frames ({dev_straight:.2f} cm on the "
          f"{len(straight)} on straights heading along the lane)")
    assert n >= 500
    # labels null a boundary shorter than 5 % of the image height (a corner sliver, sim v5); 6 of
    # the 13 misses without the border-piece search were such corner pieces just above that
    # length (25-44 px, top right). With it (border_extent 0.2): TP 502, FP 3, FN 7 — the FPs
    # are 2 hooked pieces whose 0.5 px chord is labelled null and 1 painted arrow arm
    assert precision >= 0.99   # measured 0.994 (0.998 without the border search)
    assert f1 >= 0.99          # measured 0.9901, recall 0.986 (the target: 0.99)
    assert mapd <= 0.75        # measured 0.670 px (target <= 1.0 px)
    # the seed's image-bottom estimate is exact only on a straight with the kart heading along
    # the lane: a heading error shifts the lines at the bottom row (0.6 m ahead of the kart's
    # reference point) by 0.6 m x tan(error), e.g. 10 cm at 10 degrees on the zig-zag
    assert dev_straight <= 2.0
    assert dev_mae <= 7.0


def test_circuit_generalisation(circuit_recording):
    """One lap of the circuit track, never tuned on (asphalt, red/white kerbs in the bends,
    lanes 130-160 cm wide, bends down to ~3.5 m radius both ways, a flat crossing): no false
    line, and the recall it reaches now as a floor. Lines beside a white kerb stripe (line and
    kerb merge into one wide bright band or a step, not a ridge) are found by the one-sided step
    model; the misses left are mostly short pieces far ahead (labels above the ROI at the
    crossing), wrong lines on the left in bends (shading and tyre-mark edges found first) and
    short, strongly curved pieces at the image border."""
    r, _, _ = _evaluate(circuit_recording)
    print(r.table())
    assert len(r.per_image) >= 150
    # the kerb-side lines are found by the one-sided step model now (was 0.795, recall 0.677);
    # dull lines found only with widened bands are dropped (widened_paint: 7 FP -> 3)
    assert r.images.precision >= 0.985    # measured 0.990 (3 FP; 0.976, 7 FP, before)
    assert r.images.f1 >= 0.85            # measured 0.859 (border-piece search; 0.838 without)
    assert r.mapd_mean() <= 0.9           # measured 0.817 px


def test_demo_stage_quick(quick_recording, tmp_path):
    from lanefollow.demo_stage import stage
    from vo.demo import DemoContext

    sec = stage(DemoContext(recording=quick_recording, out=tmp_path, quick=True))
    assert sec.ok, sec.markdown
    assert sec.metrics["F1"] >= 0.95 and sec.metrics["MAPD px"] <= 1.0
    assert all(Path(f).is_file() for f in sec.figures)


@pytest.mark.slow
def test_stress_set():
    """Harsh nuisances (very worn and weak lines, motion blur, strong glare and vibration):
    beyond the operating domain; a loose guard, opt-in (KARTVO_STRESS=1) to keep the suite
    short."""
    import os

    from tests.lanefollow.conftest import render_eval_recording

    if not os.environ.get("KARTVO_STRESS"):
        pytest.skip("set KARTVO_STRESS=1 to run the harsh-nuisance stress set")
    rec = render_eval_recording("cw-zigzag-harsh")
    r, _, _ = _evaluate(rec)
    print(r.table())
    # measured on sim v5 labels: F1 0.751, 3 FP, MAPD 1.31 px (the code before the step model:
    # F1 0.729, 6 FP; the earlier 0.833 with 0 FP was on sim v4 labels)
    assert r.images.fp <= 4 and r.images.f1 >= 0.74

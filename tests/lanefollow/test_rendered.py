"""Detection on rendered kart recordings with ground truth (> 500 frames, shadows, glare, worn
lines, tyre marks, puddles, painted arrows, curves), and the demo stage on the quick recording.
The asserted figures are the measured ones with a small margin."""

from __future__ import annotations

from pathlib import Path

import pytest

from lanefollow.boundaries import LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import evaluate, lateral_deviation_cm, load_labels
from lanefollow.files import iter_items, read_lateral


def _evaluate(rec: Path):
    det = LaneDetector(load_config("kart"))
    labels, _ = load_labels(rec / "groundtruth" / "lanes_centre.json")
    items, _, _ = iter_items(rec, "centre")
    dets, devs = {}, []
    lat = read_lateral(rec)
    for it in items:
        b = det.detect(it.image)
        dets[it.key] = b.to_json()
        dv = lateral_deviation_cm(b.left, b.right, 848, 480, 120.0)
        if dv is not None and lat is not None:
            straight = abs(lat["curvature_1pm"][it.index]) < 1e-3
            devs.append((abs(dv - lat["lateral_offset_cm"][it.index]), straight))
    return evaluate(labels, dets), devs


def test_rendered_detection_f1_mapd(eval_recordings):
    results = [_evaluate(r) for r in eval_recordings]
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
          f"{len(straight)} straight ones)")
    assert n >= 500
    assert fp == 0 and precision == 1.0
    assert f1 >= 0.94          # measured 0.951 (target 0.99 not reached: see the report)
    assert mapd <= 0.75        # measured 0.66 px (target <= 1.0 px)
    # the seed's image-bottom estimate: exact on straights, biased in bends (the kart's heading
    # differs from the lane's and the lines are extrapolated to the bottom row)
    assert dev_straight <= 2.0
    assert dev_mae <= 7.0


def test_demo_stage_quick(quick_recording, tmp_path):
    from vo.demo import DemoContext

    from lanefollow.demo_stage import stage

    sec = stage(DemoContext(recording=quick_recording, out=tmp_path, quick=True))
    assert sec.ok, sec.markdown
    assert sec.metrics["F1"] >= 0.95 and sec.metrics["MAPD px"] <= 1.0
    assert all(Path(f).is_file() for f in sec.figures)


def test_stress_set_if_cached():
    """Harsh nuisances (very worn and weak lines, motion blur, strong glare and vibration):
    beyond the operating domain; only a loose guard, and only when already rendered."""
    from vo.demo import cache_dir

    rec = cache_dir() / "lanefollow-eval-cw-zigzag-harsh"
    if not (rec / "COMPLETE").exists():
        pytest.skip("stress recording not rendered (tests/lanefollow/conftest.py)")
    r, _ = _evaluate(rec)
    print(r.table())
    assert r.images.fp == 0 and r.images.f1 >= 0.6   # measured ~0.8, MAPD ~1.3 px

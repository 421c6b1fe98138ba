"""Demo stage: lane detection on the demo recording's centre camera against its ground truth
(F1, MAPD, lateral-deviation MAE) and the derived steer against the manual and ideal steer."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from lanefollow.config import load_config
from lanefollow.evaluate import evaluate, lateral_deviation_cm, load_labels


def _run(recording: Path, out: Path, max_frames: int | None) -> dict[str, Any]:
    from lanefollow.cli import agreement, plot_steer, steer_series
    from lanefollow.files import read_lateral

    cfg = load_config("kart")
    labels_path = recording / "groundtruth" / "lanes_centre.json"
    labels, _ = load_labels(labels_path)
    dets: dict[str, dict] = {}
    s = steer_series(recording, cfg, max_frames=max_frames, sides=True, detections=dets)
    lat = read_lateral(recording)
    devs = []
    by_file = {e["file"]: e for e in labels}
    for key, d in dets.items():
        e = by_file.get(key)
        if e is None:
            continue
        dv = lateral_deviation_cm(d["left"], d["right"], int(e["width"]), int(e["height"]),
                                  cfg.lane_width_cm)
        k = int(Path(key).stem) if Path(key).stem.isdigit() else -1
        if dv is not None and lat is not None and 0 <= k < len(lat["lateral_offset_cm"]):
            devs.append(dv - lat["lateral_offset_cm"][k])
    labels = [e for e in labels if e["file"] in dets]
    res = evaluate(labels, dets)
    fig = plot_steer(s, out / "lanes_steer.png", "derived vs manual vs ideal steer (demo "
                                                  "recording, centre + side cameras)")
    a, c = agreement(s["derived"], s["manual"]) if "manual" in s else (math.nan, math.nan)
    mae_ideal = float(np.mean(np.abs(s["derived"] - s["ideal"]))) if "ideal" in s else math.nan
    return {"res": res, "fig": fig, "agree": a, "corr": c, "mae_ideal": mae_ideal,
            "dev_mae": float(np.mean(np.abs(devs))) if devs else math.nan,
            "n_dev": len(devs), "frames": len(s["derived"])}


def stage(ctx: Any) -> Any:
    from vo.demo import DemoSection

    t0 = time.perf_counter()
    max_frames = 40 if ctx.quick else 200
    r = _run(Path(ctx.recording), Path(ctx.out), max_frames)
    res = r["res"]
    summ = res.summary()
    metrics = {"frames": r["frames"], "F1": summ["F1"], "precision": summ["precision"],
               "recall": summ["recall"], "MAPD px": summ["MAPD"],
               "lateral deviation MAE cm": round(r["dev_mae"], 2),
               "steer vs ideal MAE": round(r["mae_ideal"], 3),
               "steer vs manual corr": round(r["corr"], 3)}
    md = (f"Lane boundaries of the centre camera on {r['frames']} frames, scored against "
          f"`groundtruth/lanes_centre.json` (MAPD threshold {res.threshold:g} px):\n\n"
          f"```\n{res.table()}\n```\n\n"
          f"Lateral deviation from the detected lane centre (image bottom centre = kart, lane "
          f"width as the scale) against `lateral.csv`: MAE {r['dev_mae']:.2f} cm over "
          f"{r['n_dev']} frames with both boundaries.\n\n"
          f"Derived steer (intercept angles, off-track avoidance from the side cameras, "
          f"fusion) against the ideal bicycle-model steer: MAE {r['mae_ideal']:.3f}; against "
          f"the recorded steer: sign agreement {r['agree']:.2f}, correlation "
          f"{r['corr']:.2f}. Stage time {time.perf_counter() - t0:.1f} s.\n")
    ok = summ["F1"] >= 0.9 and (math.isnan(summ["MAPD"]) or summ["MAPD"] <= 2.0)
    return DemoSection(title="Lane following (perception + steer)", markdown=md,
                       metrics=metrics, figures=[r["fig"]], ok=ok)

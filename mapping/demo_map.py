"""Demo stage "20-map": a geo-tagged map from lap 1 of the demo recording, retrieval and a
metric monocular VO of lap 2 against it (scale and position from the map), with figures."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np


def lap_split(recording: Path) -> int:
    """First frame of lap 2 (frames / laps of recording.json)."""
    meta = json.loads((Path(recording) / "recording.json").read_text(encoding="utf-8"))
    laps = float(meta.get("laps", 1) or 1)
    return int(round(int(meta["frames"]) / laps)) if laps >= 2 else int(meta["frames"]) // 2


def stage(ctx: Any) -> Any:
    from mapping.geomap import build_map
    from retrieval.config import RetrievalConfig
    from retrieval.evaluate import position_hits, recall_at
    from retrieval.localise import MapLocaliser
    from retrieval.mapfile import load_map
    from vo.commands.odometry import main as odometry
    from vo.demo import DemoSection
    from vo.evaluate import ate
    from vo.features import FeatureExtractor
    from vo.fileio import atomic_write_text
    from vo.sources import open_source
    from vo.trajectory import Trajectory

    rec, out = Path(ctx.recording), Path(ctx.out)
    out.mkdir(parents=True, exist_ok=True)
    split = lap_split(rec)
    tags = rec / "groundtruth" / "geotags.csv"
    map_frames, q_start, vo_frames = slice(0, split), split, f"{split}:"
    if ctx.quick:
        # the quick recording is 40 frames of one lap: the map takes the even frames (rows
        # not in the geotag file are not in the map), the VO and the queries run over all
        # frames and only the odd ones are scored. A smoke test, not a figure.
        lines = tags.read_text(encoding="utf-8").splitlines()
        tags = out / "geotags_even_frames.csv"
        atomic_write_text(tags, "\n".join(lines[:1] + lines[1::2]) + "\n")
        map_frames, q_start, vo_frames = None, 0, None
    t0 = time.perf_counter()
    mapdir = out / "geomap_lap1"
    cfg = RetrievalConfig()
    build_map(rec, tags, mapdir, cfg, frames=map_frames, workers=2, overwrite=True,
              processes=False)   # threads: works from any host process
    t_build = time.perf_counter() - t0
    gm = load_map(mapdir)
    ctx.results["geomap_lap1"] = mapdir     # the loop-closure stage holds its graph to it
    # retrieval of every 4th lap-2 frame against the ground truth (2 m radius)
    src = open_source(rec, cam="centre", frames=slice(q_start, None))
    loc = MapLocaliser(gm, src.camera)
    fx = FeatureExtractor(cfg.features, n_features=cfg.n_features)
    gt = src.groundtruth
    ranked, qpos = [], []
    for k, fr in enumerate(src):
        if (k % 2 == 0) if ctx.quick else (k % 4):
            continue
        f = fx.extract(fr.image)
        r = loc.query(src.camera.undistort_points(f.xy), f.descriptors, k=5)
        ranked.append([c.map_row for c in r.candidates])
        qpos.append(gt.poses[k, :3, 3])
    rec_k = recall_at(position_hits(np.array(qpos), gm.position, 2.0), ranked, (1, 5))
    # metric VO of lap 2
    traj_path = out / "vo_lap2_metric.txt"
    odometry([str(rec), "--camera", "centre", *(["--frames", vo_frames] if vo_frames else []),
              "--map", str(mapdir), "-o", str(traj_path), "-q", "--overwrite"])
    est = Trajectory.load(traj_path)
    e = ate(gt, est, "se3")
    path = gt.path_length()
    scale = json.loads(traj_path.with_suffix(".scale.json").read_text())
    metrics = {"map frames (lap 1)": len(gm), "map build s": round(t_build, 1),
               "recall@1 (2 m)": round(rec_k[1], 3), "recall@5 (2 m)": round(rec_k[5], 3),
               "verified keyframes": scale["verified"],
               "metric VO ATE SE(3) m": round(e.rmse, 3),
               "ATE % of lap": round(100 * e.rmse / max(path, 1e-9), 2)}
    if ctx.quick:
        md = (f"**Quick mode (smoke test, not the protocol)**: map = the even frames of a short "
              f"partial lap ({len(gm)} frames), queries = its odd frames ({len(ranked)}), VO "
              f"over all frames with `--map`; SE(3) ATE {e.rmse:.3f} m over {path:.1f} m.")
    else:
        md = (f"Map: frames 0-{split - 1} (lap 1) of the demo recording, {len(gm)} geotagged "
              f"frames, {gm.encoder.vocabs[0].size}-word RootSIFT VLAD, PCA {gm.encoder.dim}. "
              f"Queries: every 4th frame of lap 2 ({len(ranked)}), top-{cfg.verify_top} "
              "verified (essential-matrix inliers), re-ranked by distance to the position "
              "from the verified rays; a hit is a map frame within 2 m. Metric VO: "
              f"`kartvo odometry --frames {split}: --map`, scale and position from verified "
              f"keyframe retrievals (sliding window of {scale['window']}), evaluated with "
              f"SE(3) alignment only (no scale fitted): ATE {e.rmse:.3f} m over {path:.1f} m.")
    ok = rec_k[1] >= 0.9 and e.rmse <= 0.02 * path
    return DemoSection("Geo-tagged map and metric monocular VO", md, metrics,
                       [traj_path.with_suffix(".scale.png")], ok)

"""The TUM fr1/rpy retrieval protocol of issue 10: map = frames 0-74, queries = 75-149, a hit is
a map frame whose ground-truth viewing direction is within 15 deg of the query's."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from retrieval.config import RetrievalConfig
from retrieval.encoder import VladEncoder
from retrieval.localise import MapLocaliser
from retrieval.mapfile import GeoMap
from retrieval.threads import single_blas
from vo.features import FeatureExtractor


def tum_features(path: Path, kind: str = "rootsift", n: int = 1000):
    from vo.sources import open_source

    src = open_source(path)
    fx = FeatureExtractor(kind, n_features=n)
    xy, desc = [], []
    with single_blas():
        for fr in src:
            f = fx.extract(fr.image)
            xy.append(src.camera.undistort_points(f.xy))
            desc.append(f.descriptors)
    return src, xy, desc


def tum_recall(src, xy, desc, cfg: RetrievalConfig, split: int = 75) -> dict[str, float]:
    R = src.groundtruth.poses[:, :3, :3]
    z = R[:, :, 2]                                  # optical axes in the world
    ang = np.degrees(np.arccos(np.clip(z[split:] @ z[:split].T, -1.0, 1.0)))
    hit = ang <= 15.0
    enc = VladEncoder.train(desc[:split], cfg)       # map frames only
    cam = src.camera.undistorted()
    n = split
    offs = np.concatenate(([0], np.cumsum([len(x) for x in xy[:n]])))
    gm = GeoMap(cam, cfg, enc, np.arange(n), np.zeros(n), np.zeros((n, 3)),
                np.full((n, 3, 3), np.nan), enc.encode_many(desc[:n]),
                np.concatenate(xy[:n]).astype(np.float32), np.concatenate(desc[:n]), offs)
    loc = MapLocaliser(gm, cam, cfg=cfg)   # the query-time settings under test (rerank ...)
    r1, r5 = [], []
    for q in range(split, len(xy)):
        res = loc.query(xy[q], desc[q], k=5)
        top = [c.map_row for c in res.candidates]
        r1.append(hit[q - split, top[0]])
        r5.append(hit[q - split, top[:5]].any())
    return {"recall@1": float(np.mean(r1)), "recall@5": float(np.mean(r5)),
            "exists": float(hit.any(axis=1).mean())}

"""The geo-tagged map folder: a JSON manifest (format version, settings, counts, sha256 of every
array file) plus ``.npz`` arrays, written atomically (manifest last) and loaded with checks.

```
MAPDIR/
  manifest.json   {"format": "kartvo-geomap", "version": 1, "camera": {...}, "config": {...},
                   "counts": {...}, "geo_origin": [lat, lon] | null, "source": ...,
                   "files": {"vocab.npz": sha256, "frames.npz": sha256, "features.npz": sha256,
                             "pca.npz": sha256 (when PCA is used)}}
  vocab.npz       centres (V x K x D float32)
  pca.npz         mean (D), components (d x D), scale (d)
  frames.npz      frame (N int64 source indices), timestamp (N), position (N x 3, metres, the
                  map's frame), R_wc (N x 3 x 3 camera-to-world, NaN where unknown), vectors
                  (N x dim float32, the index's vectors), raw_dim ()
  features.npz    xy (M x 2 float32 undistorted px), desc (M x 128 float16), offset (N+1 int64)
```
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retrieval import RetrievalError
from retrieval.config import RetrievalConfig
from retrieval.encoder import VladEncoder
from retrieval.index import VectorIndex
from retrieval.pca import PCAWhitening
from retrieval.vocabulary import Vocabulary
from vo.camera import PinholeCamera
from vo.fileio import atomic_save_npz, atomic_write_json

FORMAT = "kartvo-geomap"
VERSION = 1
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class GeoMap:
    camera: PinholeCamera            # undistorted pinhole of ``xy``
    config: RetrievalConfig
    encoder: VladEncoder
    frame: np.ndarray                # source frame index of each map image
    timestamp: np.ndarray
    position: np.ndarray             # N x 3 metres (camera centre in the map's frame)
    R_wc: np.ndarray                 # N x 3 x 3, NaN where the geotags give no orientation
    vectors: np.ndarray              # N x dim
    xy: np.ndarray
    desc: np.ndarray
    offset: np.ndarray
    geo_origin: tuple[float, float] | None = None
    source: str = ""

    def __len__(self) -> int:
        return len(self.frame)

    def features(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = int(self.offset[i]), int(self.offset[i + 1])
        return self.xy[a:b].astype(np.float64), self.desc[a:b].astype(np.float32)

    def index(self, kind: str | None = None) -> VectorIndex:
        return VectorIndex(self.vectors, kind or self.config.index)

    @property
    def has_orientation(self) -> np.ndarray:
        return np.isfinite(self.R_wc[:, 0, 0])


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def camera_dict(cam: PinholeCamera) -> dict:
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width,
            "height": cam.height}


def save_map(out: str | Path, gm: GeoMap, extra: dict | None = None) -> Path:
    """Write the arrays, then the manifest with their checksums (a crash leaves no manifest
    that points at half-written files)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).unlink(missing_ok=True)   # a folder without manifest is not a map
    enc = gm.encoder
    files = {
        "vocab.npz": dict(centres=np.stack([v.centres for v in enc.vocabs]).astype(np.float32)),
        "frames.npz": dict(frame=gm.frame.astype(np.int64), timestamp=gm.timestamp.astype(
            np.float64), position=gm.position.astype(np.float64), R_wc=gm.R_wc.astype(
            np.float64), vectors=gm.vectors.astype(np.float32)),
        "features.npz": dict(xy=gm.xy.astype(np.float32), desc=gm.desc.astype(np.float16),
                             offset=gm.offset.astype(np.int64)),
    }
    if enc.pca is not None:
        files["pca.npz"] = dict(mean=enc.pca.mean, components=enc.pca.components,
                                scale=enc.pca.scale)
    sums = {}
    for name, arrays in files.items():
        atomic_save_npz(out / name, **arrays)
        sums[name] = sha256(out / name)
    manifest = {
        "format": FORMAT, "version": VERSION, "source": gm.source,
        "camera": camera_dict(gm.camera), "config": dataclasses.asdict(gm.config),
        "counts": {"frames": len(gm), "features": int(len(gm.xy)),
                   "with_orientation": int(gm.has_orientation.sum())},
        "vocabulary": {"words": enc.vocabs[0].size, "vocabularies": len(enc.vocabs),
                       "descriptor_dim": enc.desc_dim},
        "pca": None if enc.pca is None else {"dim": enc.pca.dim, "input_dim": enc.raw_dim},
        "geo_origin": None if gm.geo_origin is None else list(gm.geo_origin),
        "files": sums, **(extra or {}),
    }
    atomic_write_json(out / MANIFEST, manifest)
    return out


def _npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise RetrievalError(f"map file lacks arrays {', '.join(missing)}", path)
            return {k: z[k] for k in keys}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise RetrievalError(f"map file is unreadable or truncated ({e})", path) from e


def read_manifest(mapdir: str | Path) -> dict:
    d = Path(mapdir)
    mf = d / MANIFEST
    if not d.is_dir():
        raise RetrievalError("map folder not found", d)
    if not mf.is_file():
        raise RetrievalError("not a map folder (no manifest.json; an interrupted build?)", d)
    try:
        m = json.loads(mf.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RetrievalError(f"map manifest is unreadable ({e})", mf) from e
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise RetrievalError(f"not a kartvo map manifest (format {m.get('format')!r}, expected "
                             f"{FORMAT!r})" if isinstance(m, dict) else "not a map manifest", mf)
    v = m.get("version")
    if v != VERSION:
        raise RetrievalError(f"map format version {v} is not supported (this kartvo reads "
                             f"version {VERSION}; rebuild the map with `kartvo map build`)", mf)
    if not isinstance(m.get("files"), dict):
        raise RetrievalError("map manifest has no file checksums", mf)
    return m


def load_map(mapdir: str | Path, verify_checksums: bool = True) -> GeoMap:
    d = Path(mapdir)
    m = read_manifest(d)
    need = ["vocab.npz", "frames.npz", "features.npz"] + (["pca.npz"] if m.get("pca") else [])
    for name in need:
        p = d / name
        if name not in m["files"]:
            raise RetrievalError(f"map manifest has no checksum for {name}", d / MANIFEST)
        if not p.is_file():
            raise RetrievalError("map file missing", p)
        if verify_checksums and sha256(p) != m["files"][name]:
            raise RetrievalError("map file does not match its checksum in manifest.json "
                                 "(corrupt or modified); rebuild the map", p)
    try:
        cfg = RetrievalConfig(**m["config"]).validated()
        c = m["camera"]
        cam = PinholeCamera(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]),
                            int(c["width"]), int(c["height"]))
    except (KeyError, TypeError, ValueError) as e:
        raise RetrievalError(f"map manifest has bad settings ({e})", d / MANIFEST) from e
    voc = _npz(d / "vocab.npz", ("centres",))["centres"]
    fr = _npz(d / "frames.npz", ("frame", "timestamp", "position", "R_wc", "vectors"))
    ft = _npz(d / "features.npz", ("xy", "desc", "offset"))
    pca = None
    if m.get("pca"):
        p = _npz(d / "pca.npz", ("mean", "components", "scale"))
        pca = PCAWhitening(p["mean"], p["components"], p["scale"])
    n = len(fr["frame"])
    if (voc.ndim != 3 or fr["position"].shape != (n, 3) or fr["R_wc"].shape != (n, 3, 3)
            or len(fr["vectors"]) != n or len(ft["offset"]) != n + 1
            or int(ft["offset"][-1]) != len(ft["xy"]) or len(ft["desc"]) != len(ft["xy"])):
        raise RetrievalError("map arrays have inconsistent sizes", d)
    enc = VladEncoder(tuple(Vocabulary(c.astype(np.float32)) for c in voc), pca)
    if fr["vectors"].shape[1] != enc.dim:
        raise RetrievalError("map vectors do not fit its vocabulary/PCA", d)
    go = m.get("geo_origin")
    return GeoMap(cam, cfg, enc, fr["frame"], fr["timestamp"], fr["position"], fr["R_wc"],
                  fr["vectors"], ft["xy"], ft["desc"], ft["offset"],
                  None if go is None else (float(go[0]), float(go[1])), str(m.get("source", "")))

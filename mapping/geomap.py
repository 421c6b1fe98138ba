"""Offline build of a geo-tagged image map (the folder format of retrieval.mapfile) on Dask.

The driver reads the source, keeps the frames that have a geotag (and lie in ``frames``) and
sends chunks of grey images to the workers, which extract RootSIFT features and undistort them;
every finished chunk is saved at once under ``MAPDIR/.partial/`` (atomic), so an interrupted
build re-run with the same settings only extracts the missing chunks. The vocabulary and PCA are
learned on the driver from the map's own descriptors; the VLAD encoding of the chunks runs on the
workers again. Arrays first, the manifest last; ``.partial`` is removed at the end.

A local cluster (``LocalCluster(n_workers, processes=True)``) by default; ``scheduler`` connects
to an existing one (``tcp://host:8786``), so a city-size build runs on a cluster unchanged.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping import MapError
from retrieval.config import RetrievalConfig
from retrieval.encoder import VladEncoder
from retrieval.geotags import GeoTags, match_frames, read_geotags
from retrieval.mapfile import MANIFEST, GeoMap, save_map
from vo.camera import PinholeCamera
from vo.fileio import atomic_save_npz, atomic_write_json

log = logging.getLogger(__name__)

PARTIAL = ".partial"


@dataclass(frozen=True)
class BuildResult:
    mapdir: Path
    frames: int
    skipped_no_tag: int
    garbled_rows: int
    chunks_resumed: int
    seconds_extract: float
    seconds_encode: float
    workers: int


# ---- worker functions (top level: pickled by reference to the workers) ----------------------

def extract_chunk(images: list[np.ndarray], camera: PinholeCamera, kind: str, n: int
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Undistorted keypoints (float32) and descriptors (float32) of each grey image."""
    import cv2

    from retrieval.threads import single_blas
    from vo.features import FeatureExtractor

    cv2.setNumThreads(1)
    fx = FeatureExtractor(kind, n_features=n)
    out = []
    with single_blas():
        for g in images:
            f = fx.extract(g)
            d = f.descriptors if f.descriptors is not None else np.zeros((0, 128), np.float32)
            out.append((camera.undistort_points(f.xy).astype(np.float32), d.astype(np.float32)))
    return out


def encode_chunk(descs: list[np.ndarray], centres: np.ndarray) -> np.ndarray:
    """Raw (multi-)VLAD of each image's descriptors (before the PCA)."""
    from retrieval.vocabulary import Vocabulary

    enc = VladEncoder(tuple(Vocabulary(c) for c in centres))
    return enc.encode_many(descs)


# ---- camera poses from the geotags ---------------------------------------------------------

def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_R(q: np.ndarray) -> np.ndarray:
    from vo.trajectory import quat_to_rot

    return quat_to_rot(np.asarray(q, dtype=np.float64).reshape(1, 4))[0]


def read_mount(source_path: Path, cam: str) -> np.ndarray | None:
    """``T_body_cam`` of a kart recording's camera (intrinsics.json "mount"), else None."""
    p = Path(source_path) / cam / "intrinsics.json"
    try:
        m = json.loads(p.read_text(encoding="utf-8")).get("mount") or {}
        T = np.asarray(m["T_body_cam"], dtype=np.float64)
        return T if T.shape == (4, 4) and np.isfinite(T).all() else None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def camera_poses(tags: GeoTags, rows: np.ndarray, mount: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (N x 3) and camera-to-world rotations (N x 3 x 3, NaN if unknown).

    ``yaw_deg`` is a vehicle heading: with a camera mount (kart recordings) the camera pose is
    body(yaw, xyz) @ T_body_cam; without one the camera is at the tagged point, orientation
    unknown. ``qx..qw`` is taken as the camera's own rotation."""
    P = tags.xyz[rows].copy()
    R = np.full((len(rows), 3, 3), np.nan)
    for j, r in enumerate(rows):
        if tags.quat is not None:
            R[j] = _quat_R(tags.quat[r])
        elif tags.yaw is not None and mount is not None:
            Tb = np.eye(4)
            Tb[:3, :3] = _rot_z(float(tags.yaw[r]))
            Tb[:3, 3] = tags.xyz[r]
            T = Tb @ mount
            P[j], R[j] = T[:3, 3], T[:3, :3]
    return P, R


# ---- the build -------------------------------------------------------------------------------

def _settings_key(source: Path, geotags: str | Path, frames: slice | None,
                  cfg: RetrievalConfig, cam: str) -> str:
    """What the partial chunks depend on (a resumed build must have the same)."""
    from retrieval.mapfile import sha256

    fr = None if frames is None else [frames.start, frames.stop, frames.step]
    h = hashlib.sha256(json.dumps({"source": str(Path(source).resolve()), "cam": cam,
                                   "geotags": sha256(Path(geotags)), "frames": fr,
                                   "features": cfg.features, "n": cfg.n_features}).encode())
    return h.hexdigest()[:16]


def check_output(out: Path, overwrite: bool) -> None:
    """Refuse an output that cannot be written, before any long work starts."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MapError("output exists and is not a folder", out)
    if (out / MANIFEST).exists() and not overwrite:
        raise MapError("output folder already holds a map (use --overwrite to replace it)", out)
    if out.is_dir() and any(p.name not in (PARTIAL,) for p in out.iterdir()) \
            and not (out / MANIFEST).exists() and not (out / PARTIAL).exists() and not overwrite:
        raise MapError("output folder exists and is not a map (use --overwrite)", out)
    parent = out if out.exists() else out.parent
    while not parent.exists():
        parent = parent.parent
    import os

    if not os.access(parent, os.W_OK):
        raise MapError("output folder is not writable", parent)


class _Cluster:
    """A Dask client on a LocalCluster (default) or an existing scheduler."""

    def __init__(self, workers: int | None, scheduler: str | None, processes: bool = True):
        from dask.distributed import Client, LocalCluster

        # distributed sets its loggers to INFO when imported: its start-up chatter is not ours
        for name in ("distributed", "distributed.scheduler", "distributed.nanny",
                     "distributed.core", "distributed.http.proxy", "distributed.worker"):
            logging.getLogger(name).setLevel(max(logging.WARNING, log.getEffectiveLevel()))
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout="10s")
            else:
                import warnings

                with warnings.catch_warnings():
                    # the scheduler's HTTP endpoint (health checks; no dashboard) moves off a
                    # busy :8787 by itself and warns about it
                    warnings.filterwarnings("ignore", message="Port .* is already in use")
                    self.cluster = LocalCluster(n_workers=max(1, workers or 1),
                                                threads_per_worker=1, processes=processes,
                                                dashboard_address=None)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as e:
            raise MapError(f"cannot reach the Dask scheduler {scheduler or '(local)'}: {e}"
                           ) from e
        except RuntimeError as e:   # e.g. "Nanny failed to start" in a script without the
            raise MapError(        # `if __name__ == "__main__":` guard spawned workers need
                f"cannot start local Dask workers ({e}); a script that builds maps with "
                "worker processes needs an `if __name__ == \"__main__\":` guard, or use "
                "processes=False") from e
        self.n_workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def close(self) -> None:
        if self.cluster is not None:
            # a worker that loses the scheduler while the cluster shuts down logs a heartbeat
            # error with a trace (harmless, but users read it as a crash): quiet them first
            try:
                self.client.run(_quiet_distributed_logs)
                self.client.run_on_scheduler(_quiet_distributed_logs)
            except Exception as e:  # noqa: BLE001 - a worker already gone: nothing to quiet
                log.debug("could not quiet the Dask logs before closing: %s", e)
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _quiet_distributed_logs() -> None:
    """Run in each worker and the scheduler before a local cluster closes."""
    for name in ("distributed", "distributed.worker", "distributed.nanny", "distributed.core",
                 "distributed.comm", "distributed.scheduler", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _chunks(seq: list, size: int) -> Iterator[tuple[int, list]]:
    for i in range(0, len(seq), size):
        yield i // size, seq[i:i + size]


def build_map(source: str | Path, geotags: str | Path, out: str | Path,
              cfg: RetrievalConfig | None = None, frames: slice | None = None,
              workers: int | None = 2, scheduler: str | None = None, cam: str = "centre",
              source_type: str | None = None, overwrite: bool = False, chunk: int = 16,
              processes: bool = True,
              progress: Callable[[Iterator, int, str], Iterator] | None = None) -> BuildResult:
    """Build MAPDIR ``out`` from the geotagged frames of ``source`` (see the module text)."""
    from vo.sources import detect_source_type, open_source

    cfg = (cfg or RetrievalConfig()).validated()
    out = Path(out)
    check_output(out, overwrite)
    tags = read_geotags(geotags)
    for ln, why in tags.skipped[:5]:
        log.warning("%s line %d skipped: %s", geotags, ln, why)
    if len(tags.skipped) > 5:
        log.warning("%s: %d garbled rows skipped in all", geotags, len(tags.skipped))
    kind = source_type or detect_source_type(source)
    kw = {"cam": cam} if kind == "kartlog" else {}
    src = open_source(source, kind, frames=frames, **kw) if frames is not None else \
        open_source(source, kind, **kw)
    camera = src.camera
    ucam = camera.undistorted()
    mount = read_mount(Path(source), cam) if kind == "kartlog" else None

    # pass 1 over the source (cheap without decoding would be nicer; the readers decode):
    # which frames are tagged, their images to the workers in chunks
    prog = progress or (lambda it, total, desc: it)
    t0 = time.perf_counter()
    if overwrite and (out / MANIFEST).exists():
        (out / MANIFEST).unlink()
    part = out / PARTIAL
    part.mkdir(parents=True, exist_ok=True)
    _write_settings(part, _settings_key(Path(source), geotags, frames, cfg, cam))
    cluster = _Cluster(workers, scheduler, processes)
    try:
        from dask.distributed import as_completed

        client = cluster.client
        idx: list[int] = []
        ts: list[float] = []
        rows_l: list[int] = []
        pending = as_completed()
        fut_file: dict = {}
        buf: list[np.ndarray] = []
        n_total, resumed, n_chunks = 0, 0, 0

        def end_chunk() -> None:
            nonlocal buf, resumed, n_chunks
            ids = idx[n_chunks * chunk:]
            f = part / f"feat_{n_chunks:05d}.npz"
            if _chunk_ok(f, ids):
                resumed += 1
            else:
                fu = client.submit(extract_chunk, buf, camera, cfg.features, cfg.n_features,
                                   pure=False)
                fut_file[fu] = (f, ids)
                pending.add(fu)
            buf = []
            n_chunks += 1

        def drain(limit: int) -> None:
            # keep at most ``limit`` chunks in flight; save each finished chunk at once
            while pending.count() > limit:
                fu = next(pending)
                f, ids = fut_file.pop(fu)
                _save_chunk(f, ids, fu.result())

        for fr in prog(iter(src), len(src), "features"):
            n_total += 1
            h, w = fr.image.shape[:2]
            if (camera.width and w != camera.width) or (camera.height and h != camera.height):
                raise MapError(f"frame {fr.index} is {w}x{h}, the camera "
                               f"{camera.width}x{camera.height}", source)
            row = int(match_frames(tags, np.array([fr.index]), np.array([fr.timestamp]))[0])
            if row < 0:
                continue
            idx.append(int(fr.index))
            ts.append(float(fr.timestamp))
            rows_l.append(row)
            buf.append(fr.image if fr.image.ndim == 2 else _grey(fr.image))
            if len(buf) == chunk:
                end_chunk()
                drain(2 * cluster.n_workers)
        if not idx:
            raise MapError(f"no frame of the source has a geotag in {geotags} "
                           f"({n_total} frames, {len(tags)} tag rows keyed by "
                           f"{tags.key_kind})", source)
        if buf:
            end_chunk()
        drain(0)
        t_extract = time.perf_counter() - t0
        feats = []
        for ci in range(n_chunks):
            ids = idx[ci * chunk:(ci + 1) * chunk]
            f = part / f"feat_{ci:05d}.npz"
            if not _chunk_ok(f, ids):
                raise MapError(f"partial chunk {f.name} does not match the frames (delete "
                               f"{part} and rebuild)", f)
            feats.extend(_load_chunk(f))
        t1 = time.perf_counter()
        descs = [d for _, d in feats]
        vocabs = VladEncoder.train_vocabs(descs, cfg)
        centres = np.stack([v.centres for v in vocabs])
        cf = client.scatter(centres, broadcast=True)
        enc_f = [client.submit(encode_chunk, descs[i:i + chunk], cf, pure=False)
                 for i in range(0, len(descs), chunk)]
        V = np.concatenate([f.result() for f in prog(iter(enc_f), len(enc_f), "encoding")])
        enc = VladEncoder(vocabs).with_pca(V, cfg)
        vectors = enc.reduce(V)
        t_encode = time.perf_counter() - t1
        rows = np.asarray(rows_l, dtype=np.int64)
        P, R = camera_poses(tags, rows, mount)
        offs = np.concatenate(([0], np.cumsum([len(x) for x, _ in feats]))).astype(np.int64)
        gm = GeoMap(ucam, cfg, enc, np.asarray(idx, np.int64), np.asarray(ts, np.float64), P, R,
                    vectors, np.concatenate([x for x, _ in feats]).reshape(-1, 2),
                    np.concatenate(descs).reshape(-1, enc.desc_dim), offs, tags.geo_origin,
                    str(Path(source)))
        save_map(out, gm, extra={"build": {
            "workers": cluster.n_workers, "frames_in_source": n_total,
            "frames_without_tag": n_total - len(idx), "garbled_tag_rows": len(tags.skipped),
            "seconds_extract": round(t_extract, 2), "seconds_encode": round(t_encode, 2),
            "geotags": str(geotags), "cam": cam}})
        shutil.rmtree(part, ignore_errors=True)
        return BuildResult(out, len(idx), n_total - len(idx), len(tags.skipped), resumed,
                           t_extract, t_encode, cluster.n_workers)
    finally:
        cluster.close()


def _grey(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _write_settings(part: Path, key: str) -> None:
    f = part / "settings.json"
    if f.exists():
        try:
            old = json.loads(f.read_text(encoding="utf-8")).get("key")
        except (OSError, ValueError):
            old = None
        if old != key:
            # other settings: the chunks are stale
            for c in part.glob("feat_*.npz"):
                c.unlink()
    atomic_write_json(f, {"key": key})


def _save_chunk(f: Path, ids: list[int], res: list[tuple[np.ndarray, np.ndarray]]) -> None:
    lens = np.array([len(x) for x, _ in res], dtype=np.int64)
    atomic_save_npz(f, frames=np.asarray(ids, np.int64), lens=lens,
                    xy=np.concatenate([x for x, _ in res]).reshape(-1, 2),
                    desc=np.concatenate([d for _, d in res]).reshape(-1, 128))


def _chunk_ok(f: Path, ids: list[int]) -> bool:
    """A saved chunk of exactly these frames (unreadable = redo it)."""
    if not f.exists():
        return False
    try:
        with np.load(f, allow_pickle=False) as z:
            return [int(i) for i in z["frames"]] == [int(i) for i in ids]
    except Exception:  # noqa: BLE001 - any damage to a partial file means: extract again
        return False


def _load_chunk(f: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    with np.load(f, allow_pickle=False) as z:
        lens, xy, desc = z["lens"], z["xy"], z["desc"]
    o = np.concatenate(([0], np.cumsum(lens)))
    return [(xy[o[i]:o[i + 1]], desc[o[i]:o[i + 1]]) for i in range(len(lens))]

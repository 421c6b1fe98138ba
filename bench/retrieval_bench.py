"""Retrieval timings (issue 10), every figure measured in the same run.

    .venv/bin/python bench/retrieval_bench.py [--map-size 14000] [--queries 200] [--images 400]

1. VLAD encoding ms/image (1000 RootSIFT descriptors of a rendered frame, 64 words, raw 8192-D
   then PCA 256), against the bare nearest-word assignment it is built on.
2. Query ms over a 14 000-image map (synthetic unit vectors, the seed study's map size) for
   BallTree, exact numpy and faiss (flat L2), at 8192-D (raw VLAD) and 256-D (PCA), with the
   top-5 agreement with exact search. Targets: query <= 2 ms.
3. Build throughput of the Dask encoding stage (VLAD of stored descriptors; feature extraction
   excluded) with 1 and 2 local workers: images/s and images/s/core. Target >= 20/s/core.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from retrieval.index import VectorIndex  # noqa: E402
from retrieval.pca import fit_pca  # noqa: E402
from retrieval.threads import single_blas  # noqa: E402
from retrieval.vlad import vlad  # noqa: E402
from retrieval.vocabulary import Vocabulary, kmeans  # noqa: E402


def real_descriptors(n_images: int) -> list[np.ndarray]:
    """RootSIFT descriptors of rendered frames (random unit vectors if no recording)."""
    try:
        from vo.demo import ensure_recording
        from vo.features import FeatureExtractor
        from vo.sources import open_source

        src = open_source(ensure_recording(quick=True), cam="centre")
        fx = FeatureExtractor("rootsift", n_features=1000)
        out = []
        for i, fr in enumerate(src):
            if i >= n_images:
                break
            out.append(fx.extract(fr.image).descriptors)
        return out
    except Exception as e:  # noqa: BLE001 - the bench still runs without the renderer
        print(f"(no recording: {e}; random descriptors)")
        rng = np.random.default_rng(0)
        d = [np.abs(rng.normal(0, 1, (1000, 128))).astype(np.float32) for _ in range(n_images)]
        return [x / np.linalg.norm(x, axis=1, keepdims=True) for x in d]


def timed(f, reps: int) -> float:
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps


def bench_encoding(descs: list[np.ndarray]) -> np.ndarray:
    with single_blas():
        voc = Vocabulary(kmeans(np.concatenate(descs)[::4], 64, seed=0))
        t_assign = timed(lambda: [voc.assign(d) for d in descs], 3) / len(descs)
        t_vlad = timed(lambda: [vlad(d, voc) for d in descs], 3) / len(descs)
        # 300 VLADs of descriptor sets drawn from the pooled frames: enough to learn 256 dims
        pool = np.concatenate(descs)
        rng = np.random.default_rng(0)
        V = np.array([vlad(pool[rng.choice(len(pool), 1000, replace=False)], voc)
                      for _ in range(300)])
        p = fit_pca(V, 256)
        t_pca = timed(lambda: p.transform(V), 5) / len(descs)
    print("\n1. VLAD encoding (64 words, 1000 RootSIFT per image, one BLAS thread)")
    print(f"   nearest-word assignment alone {1e3 * t_assign:7.3f} ms/image")
    print(f"   VLAD (assignment, residuals, intra, power, L2) {1e3 * t_vlad:7.3f} ms/image "
          f"({t_vlad / t_assign:.2f}x the assignment)")
    print(f"   PCA-whitening 8192 -> {p.dim} {1e3 * t_pca:7.3f} ms/image")
    return V


def bench_query(n_map: int, n_q: int) -> None:
    rng = np.random.default_rng(1)
    print(f"\n2. query over a {n_map}-image map ({n_q} queries, k=5, ms/query)")
    try:
        import faiss  # noqa: F401
        kinds = ("exact", "balltree", "faiss")
    except ImportError:
        kinds = ("exact", "balltree")
        print("   (faiss-cpu not installed: pip install faiss-cpu)")
    print(f"   {'dim':>5} {'kind':>9} {'build s':>8} {'ms/query':>9} {'vs exact':>9} "
          f"{'top-5 = exact':>14}")
    for dim in (8192, 256):
        X = rng.normal(0, 1, (n_map, dim)).astype(np.float32)
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        # queries near map vectors (a realistic nearest-neighbour structure)
        Q = X[rng.choice(n_map, n_q)] + rng.normal(0, 0.5 / np.sqrt(dim), (n_q, dim)).astype(
            np.float32)
        res = {}
        for kind in kinds:
            t0 = time.perf_counter()
            idx = VectorIndex(X, kind)
            tb = time.perf_counter() - t0
            reps = Q[: max(5, n_q // (20 if (kind == "balltree" and dim > 1000) else 1))]
            with single_blas():
                idx.query(reps[:2], 5)
                t0 = time.perf_counter()
                top = np.concatenate([idx.query(q, 5)[1] for q in reps])
                tq = (time.perf_counter() - t0) / len(reps)
            res[kind] = (tb, tq, top)
        e = res["exact"]
        for kind, (tb, tq, top) in res.items():
            agree = float(np.mean(top == e[2][: len(top)]))
            print(f"   {dim:5d} {kind:>9} {tb:8.2f} {1e3 * tq:9.3f} {tq / e[1]:8.2f}x "
                  f"{agree:14.3f}")


def bench_build(descs: list[np.ndarray], n_images: int) -> None:
    from dask.distributed import Client, LocalCluster

    from mapping.geomap import encode_chunk

    with single_blas():
        voc = kmeans(np.concatenate(descs)[::4], 64, seed=0)[None]
    imgs = [descs[i % len(descs)] for i in range(n_images)]
    chunks = [imgs[i:i + 16] for i in range(0, n_images, 16)]
    print(f"\n3. Dask build, encoding stage ({n_images} images of 1000 descriptors, chunks of "
          "16; feature extraction excluded)")
    base = None
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cl, Client(cl) as c:
            cf = c.scatter(voc, broadcast=True)
            c.gather([c.submit(encode_chunk, chunks[0], cf, pure=False)])   # warm up
            t0 = time.perf_counter()
            futs = [c.submit(encode_chunk, ch, cf, pure=False) for ch in chunks]
            c.gather(futs)
            dt = time.perf_counter() - t0
        rate = n_images / dt
        base = base or rate
        print(f"   {workers} worker(s): {rate:7.1f} images/s, {rate / workers:7.1f} "
              f"images/s/core ({rate / base:.2f}x one worker)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map-size", type=int, default=14000)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--images", type=int, default=400, help="images for the build stage")
    a = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    descs = real_descriptors(40)
    bench_encoding(descs)
    bench_query(a.map_size, a.queries)
    bench_build(descs, a.images)


if __name__ == "__main__":
    main()

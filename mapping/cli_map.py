"""``kartvo map build`` and ``kartvo map query``: geo-tagged image maps (mapping.geomap) and
retrieval against them (retrieval.localise)."""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
from pathlib import Path

from mapping import MapError
from vo.cliutil import add_overwrite_option, apply_common, make_parser, progress

QUERY_CSV_HEAD = "query,rank,map_frame,distance,inliers,x,y,z"  # how `map query -o` begins

log = logging.getLogger(__name__)


def parse_frames(text: str) -> slice:
    try:
        from vo.cliutil import parse_frames as vo_parse
    except ImportError:  # pragma: no cover - older vo
        vo_parse = None
    if vo_parse is not None:
        return vo_parse(text)
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise MapError(f"--frames expects START:STOP (a Python slice), got {text!r}") from None
    return slice(a, b)


def _source_kw(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source-type", help="force the source type (see vo.sources.SOURCE_TYPES)")
    p.add_argument("--camera", default="centre", help="camera of a kart recording (centre)")
    p.add_argument("--frames", help="START:STOP: only these frames of the source (Python "
                   "slice; frame indices are kept in the outputs)")


def build_main(argv: list[str]) -> int:
    from retrieval.config import RetrievalConfig

    p = make_parser("map build", "Build a geo-tagged image map (VLAD vocabulary, PCA, index "
                    "vectors, features for verification) from the geotagged frames of a source.")
    p.add_argument("source")
    p.add_argument("--geotags", help="geotag CSV (default: SOURCE/groundtruth/geotags.csv)")
    p.add_argument("-o", "--out", required=True, help="map folder to write")
    _source_kw(p)
    p.add_argument("--vocab-size", type=int, default=None, help="visual words (default 64)")
    p.add_argument("--vocabularies", type=int, default=None,
                   help="vocabularies from different seeds (default 1)")
    p.add_argument("--pca", type=int, default=None, help="PCA-whitening dimension, 0 = none "
                   "(default 256, capped at the map size - 1)")
    p.add_argument("--features", choices=("sift", "rootsift"), default=None)
    p.add_argument("--n-features", type=int, default=None, help="features per image (1000)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="local Dask workers (default: CPU count, at most 4)")
    g.add_argument("--scheduler", help="address of an existing Dask scheduler "
                   "(tcp://host:8786) instead of a local cluster")
    p.add_argument("--overwrite", action="store_true", help="replace an existing map")
    args = p.parse_args(argv)
    apply_common(args)
    for name in ("distributed", "tornado", "bokeh"):   # Dask's INFO chatter
        logging.getLogger(name).setLevel(logging.WARNING)
    from mapping.geomap import build_map, check_output

    check_output(Path(args.out), args.overwrite)
    cfg = RetrievalConfig().replace(vocab_size=args.vocab_size, pca_dim=args.pca,
                                    n_vocabs=args.vocabularies, features=args.features,
                                    n_features=args.n_features)
    if args.workers is not None and args.workers < 1:
        raise MapError(f"--workers must be at least 1, got {args.workers}")
    geotags = Path(args.geotags) if args.geotags else Path(args.source) / "groundtruth" / \
        "geotags.csv"
    if not geotags.is_file():
        raise MapError("the source has no geotags (give --geotags FILE: a CSV with "
                       "index|frame|timestamp and x,y,z or lat,lon)", geotags)
    frames = parse_frames(args.frames) if args.frames else None
    workers = args.workers or min(4, os.cpu_count() or 1)
    r = build_map(args.source, geotags, args.out, cfg, frames=frames, workers=workers,
                  scheduler=args.scheduler, cam=args.camera, source_type=args.source_type,
                  overwrite=args.overwrite,
                  progress=lambda it, total, desc: progress(it, total=total, desc=desc))
    print(f"kartvo map build: {r.frames} frames -> {r.mapdir} ({r.workers} Dask workers; "
          f"features {r.seconds_extract:.1f} s, vocabulary+VLAD+PCA {r.seconds_encode:.1f} s)")
    if r.skipped_no_tag:
        print(f"  {r.skipped_no_tag} frames without a geotag row are not in the map")
    if r.garbled_rows:
        print(f"  {r.garbled_rows} garbled geotag rows skipped (see the warnings)")
    if r.chunks_resumed:
        print(f"  resumed: {r.chunks_resumed} chunks of features from an interrupted build")
    return 0


def query_main(argv: list[str]) -> int:
    p = make_parser("map query", "Top-k map frames of each query frame (VLAD retrieval, "
                    "geometric verification) and the query's position in the map's frame.")
    p.add_argument("mapdir")
    p.add_argument("source")
    _source_kw(p)
    p.add_argument("-k", type=int, default=3, help="map frames per query (default 3)")
    p.add_argument("-o", "--out", required=True, help="results CSV")
    add_overwrite_option(p)
    p.add_argument("--index", choices=("exact", "balltree", "faiss"), default=None,
                   help="index kind (default: the map's, exact)")
    p.add_argument("--rerank", choices=("position", "inliers", "view"), default=None,
                   help="order of the verified candidates (default position; view = smallest "
                        "change of viewing direction, for rotating cameras)")
    p.add_argument("--verify-top", type=int, default=None,
                   help="candidates verified geometrically (default 10)")
    args = p.parse_args(argv)
    apply_common(args)
    if args.k < 1:
        raise MapError(f"-k must be at least 1, got {args.k}")
    from vo.fileio import check_output_file, starts_with

    out = check_output_file(args.out, "-o", inputs=[args.mapdir, args.source],
                            overwrite=args.overwrite, replaceable=starts_with(QUERY_CSV_HEAD),
                            kind="query table")
    from retrieval.localise import MapLocaliser
    from retrieval.mapfile import load_map
    from vo.features import FeatureExtractor
    from vo.sources import detect_source_type, open_source

    gm = load_map(args.mapdir)
    kind = args.source_type or detect_source_type(args.source)
    kw = {"cam": args.camera} if kind == "kartlog" else {}
    if args.frames:
        kw["frames"] = parse_frames(args.frames)
    src = open_source(args.source, kind, **kw)
    from retrieval.config import RetrievalConfig
    from retrieval.localise import QUERY_FIELDS

    base = RetrievalConfig()
    qcfg = gm.config.replace(**{f: getattr(base, f) for f in QUERY_FIELDS}).replace(
        rerank=args.rerank, verify_top=args.verify_top)
    loc = MapLocaliser(gm, src.camera, args.index, qcfg)
    fx = FeatureExtractor(gm.config.features, n_features=gm.config.n_features)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(QUERY_CSV_HEAD.split(","))
    n, n_loc = 0, 0
    for fr in progress(iter(src), total=len(src), desc="query"):
        h, wd = fr.image.shape[:2]
        if (wd, h) != (gm.camera.width, gm.camera.height):
            raise MapError(f"query frame {fr.index} is {wd}x{h}, the map's images "
                           f"{gm.camera.width}x{gm.camera.height}", args.source)
        f = fx.extract(fr.image)
        xy = src.camera.undistort_points(f.xy)
        res = loc.query(xy, f.descriptors, args.k)
        pos = res.position
        n += 1
        n_loc += pos is not None
        ptxt = ["", "", ""] if pos is None else [f"{v:.4f}" for v in pos]
        for rank, c in enumerate(res.candidates[:args.k], start=1):
            w.writerow([fr.index, rank, c.map_frame, f"{c.distance:.5f}", c.inliers, *ptxt])
    from vo.fileio import atomic_write_text

    atomic_write_text(out, buf.getvalue())
    print(f"kartvo map query: {n} query frames, {n_loc} localised (verified) -> {out}")
    return 0


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: kartvo map {build,query} ...\n\n"
              "  build SOURCE --geotags FILE -o MAPDIR [--frames START:STOP] [--vocab-size 64]\n"
              "        [--pca 256] [--workers N | --scheduler ADDRESS]\n"
              "  query MAPDIR SOURCE [--frames START:STOP] [-k 3] -o results.csv")
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "build":
        return build_main(rest)
    if cmd == "query":
        return query_main(rest)
    raise MapError(f"unknown map command {cmd!r} (build, query)")



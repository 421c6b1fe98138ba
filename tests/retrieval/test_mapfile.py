"""The map folder format: round trip, and refusal of old, truncated or tampered maps (library and
`kartvo map query`: one line, exit code 2, no traceback)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from retrieval import RetrievalError
from retrieval.config import RetrievalConfig
from retrieval.encoder import VladEncoder
from retrieval.mapfile import MANIFEST, GeoMap, load_map, save_map
from vo.camera import PinholeCamera
from vo.cli import main as kartvo


def small_map(n: int = 12, seed: int = 0) -> GeoMap:
    rng = np.random.default_rng(seed)
    descs = [rng.random((60, 128), dtype=np.float32) for _ in range(n)]
    cfg = RetrievalConfig(vocab_size=4, pca_dim=6, train_per_image=60)
    enc = VladEncoder.train(descs, cfg)
    xy = [rng.uniform(0, 100, (60, 2)).astype(np.float32) for _ in range(n)]
    offs = np.arange(n + 1) * 60
    R = np.tile(np.eye(3), (n, 1, 1))
    R[0] = np.nan
    return GeoMap(PinholeCamera(100.0, 100.0, 50.0, 40.0, 100, 80), cfg, enc, np.arange(n) * 2,
                  np.arange(n) * 0.1, rng.normal(0, 1, (n, 3)), R, enc.encode_many(descs),
                  np.concatenate(xy), np.concatenate(descs), offs)


@pytest.fixture(scope="module")
def mapdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("map") / "m"
    save_map(d, small_map())
    return d


def test_round_trip(mapdir: Path) -> None:
    gm, ref = load_map(mapdir), small_map()
    np.testing.assert_array_equal(gm.frame, ref.frame)
    np.testing.assert_allclose(gm.vectors, ref.vectors)
    np.testing.assert_allclose(gm.position, ref.position)
    assert np.isnan(gm.R_wc[0]).all() and gm.has_orientation.sum() == len(gm) - 1
    xy, d = gm.features(3)
    np.testing.assert_allclose(d, ref.desc[180:240], atol=1e-3)      # stored as float16
    assert gm.encoder.dim == 6 and gm.config == ref.config
    m = json.loads((mapdir / MANIFEST).read_text())
    assert m["version"] == 1 and set(m["files"]) == {"vocab.npz", "frames.npz",
                                                     "features.npz", "pca.npz"}
    # the index is rebuilt from the stored vectors: a map frame finds itself
    _, i = gm.index().query(gm.vectors[5], 1)
    assert i[0, 0] == 5


def _copy(mapdir: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(mapdir, d)
    return d


def _older_version(d: Path) -> None:
    m = json.loads((d / MANIFEST).read_text())
    m["version"] = 0
    (d / MANIFEST).write_text(json.dumps(m))


def _truncate(d: Path) -> None:
    p = d / "frames.npz"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    m = json.loads((d / MANIFEST).read_text())     # checksum updated: the truncation itself
    from retrieval.mapfile import sha256  # must be caught when reading

    m["files"]["frames.npz"] = sha256(p)
    (d / MANIFEST).write_text(json.dumps(m))


def _tamper(d: Path) -> None:
    p = d / "vocab.npz"
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


def _no_manifest(d: Path) -> None:
    (d / MANIFEST).unlink()


CASES = {"older version": (_older_version, "version 0 is not supported"),
         "truncated npz": (_truncate, "unreadable or truncated"),
         "tampered checksum": (_tamper, "does not match its checksum"),
         "no manifest": (_no_manifest, "no manifest.json")}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_maps_refused(mapdir: Path, tmp_path: Path, case: str) -> None:
    spoil, msg = CASES[case]
    d = _copy(mapdir, tmp_path)
    spoil(d)
    with pytest.raises(RetrievalError, match=msg):
        load_map(d)


@pytest.mark.parametrize("case", ["older version", "tampered checksum"])
def test_bad_maps_one_line_in_cli(mapdir: Path, tmp_path: Path, capsys, case: str) -> None:
    spoil, msg = CASES[case]
    d = _copy(mapdir, tmp_path)
    spoil(d)
    rc = kartvo(["map", "query", str(d), str(tmp_path), "-o", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("kartvo: error:") and msg in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.csv").exists()

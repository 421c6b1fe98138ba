"""PLY points and line sets, `kartvo view` PNGs, and the matplotlib fallback when Open3D cannot
be imported or cannot render (this machine has no Vulkan/EGL: Open3D's offscreen renderer
raises, so the fallback is what runs here)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping import MapError
from mapping.view import (
    plot_before_after,
    read_ply_points,
    top_axes,
    trajectory_lineset,
    view,
    write_ply,
)
from vo.cli import main as kartvo
from vo.trajectory import Trajectory

KARTVO = Path(sys.executable).with_name("kartvo")


def _circle(n: int = 60, r: float = 5.0) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3], T[:, 2, 3] = r * np.cos(th), r * np.sin(th)
    return T


def _png_ok(p: Path) -> None:
    import cv2

    img = cv2.imread(str(p))
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5          # not a blank canvas


def test_ply_round_trip_points_colours_edges(tmp_path: Path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    write_ply(tmp_path / "p.ply", pts, rgb)
    xyz, col = read_ply_points(tmp_path / "p.ply")
    np.testing.assert_array_equal(xyz, pts)
    np.testing.assert_array_equal(col, rgb)
    lp, le = trajectory_lineset([_circle()[:, :3, 3], _circle(10, 2)[:, :3, 3]],
                                [np.array([[0, 59]]), None])
    assert len(lp) == 70 and len(le) == 59 + 1 + 9
    write_ply(tmp_path / "l.ply", lp, edges=le)
    xyz, _ = read_ply_points(tmp_path / "l.ply")
    np.testing.assert_allclose(xyz, lp)


def test_open3d_reads_our_line_set(tmp_path: Path):
    o3d = pytest.importorskip("open3d")
    lp, le = trajectory_lineset([_circle()[:, :3, 3]])
    write_ply(tmp_path / "l.ply", lp, edges=le)
    ls = o3d.io.read_line_set(str(tmp_path / "l.ply"))
    assert len(ls.points) == len(lp) and len(ls.lines) == len(le)
    np.testing.assert_array_equal(np.asarray(ls.lines), le)


def test_ascii_ply_and_bad_ply(tmp_path: Path):
    f = tmp_path / "a.ply"
    f.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n1 2 3\n4 5 6\n")
    xyz, col = read_ply_points(f)
    np.testing.assert_allclose(xyz, [[1, 2, 3], [4, 5, 6]])
    assert col is None
    for text, msg in [("hello", "not a PLY"),
                      ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
                       "x, y, z"),
                      ("ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n"
                       "property float y\nproperty float z\nend_header\n", "ends before"),
                      ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float "
                       "y\nproperty float z\nend_header\nnan 0 0\n", "not finite")]:
        f.write_text(text)
        with pytest.raises(MapError, match=msg):
            read_ply_points(f)


@settings(max_examples=40, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_ply_is_maperror_or_points(tmp_path_factory, data):
    f = tmp_path_factory.mktemp("ply") / "f.ply"
    f.write_bytes(b"ply\nformat ascii 1.0\n" + data)
    try:
        xyz, _ = read_ply_points(f)
    except MapError:
        return
    assert xyz.ndim == 2 and xyz.shape[1] == 3


def test_view_png_without_display_falls_back(tmp_path: Path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    T = _circle()
    pts = np.random.default_rng(1).normal(size=(200, 3)) * 3
    used, out = view([T[:, :3, 3]], ["circle"], pts, tmp_path / "v.png",
                     loops=[np.array([[0, 59]])], axes=top_axes(T))
    assert used in ("open3d offscreen", "matplotlib") and out.exists()
    _png_ok(out)
    with pytest.raises(MapError, match="no display"):
        view([T[:, :3, 3]], ["circle"], None, None)


def test_matplotlib_when_open3d_cannot_import(tmp_path: Path, monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)      # import open3d -> ImportError
    used, out = view([_circle()[:, :3, 3]], ["c"], None, tmp_path / "m.png")
    assert used == "matplotlib"
    _png_ok(out)
    with pytest.raises(MapError, match="unknown renderer"):
        view([_circle()[:, :3, 3]], ["c"], None, tmp_path / "m.png", renderer="vtk")


def test_before_after_plot(tmp_path: Path):
    T = _circle()
    drift = T[:, :3, 3] * np.linspace(1, 1.2, len(T))[:, None]
    p = plot_before_after(tmp_path / "ba.png", T[:, :3, 3], drift, T[:, :3, 3] + 0.01,
                          np.array([[0, 59], [1, 58]]), axes=top_axes(T))
    _png_ok(p)
    assert top_axes(T) == (0, 2)          # camera y is down: the top view is x-z


def test_view_command(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    T = _circle()
    gt = Trajectory(np.arange(len(T), dtype=float), T)
    gt.save(tmp_path / "gt.txt", "tum")
    E = T.copy()
    E[:, :3, 3] *= 0.5
    Trajectory(gt.timestamps, E).save(tmp_path / "est.txt", "tum")
    write_ply(tmp_path / "pts.ply", np.random.default_rng(2).normal(size=(30, 3)))
    rc = kartvo(["view", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                 "--points", str(tmp_path / "pts.ply"), "-o", str(tmp_path / "v.png"),
                 "--export-ply", str(tmp_path / "lines.ply"), "-q"])
    out = capsys.readouterr().out
    assert rc == 0 and "ATE 0.000 m" in out and "30 points" in out
    _png_ok(tmp_path / "v.png")
    xyz, _ = read_ply_points(tmp_path / "lines.ply")
    assert len(xyz) == 2 * len(T)


def test_view_command_bad_input_one_line(tmp_path: Path):
    (tmp_path / "t.txt").write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    (tmp_path / "bad.ply").write_text("nope")
    r = subprocess.run([str(KARTVO), "view", str(tmp_path / "t.txt"), "--points",
                        str(tmp_path / "bad.ply"), "-o", str(tmp_path / "v.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a PLY" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0

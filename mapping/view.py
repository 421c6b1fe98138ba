"""Looking at trajectories and landmarks: PLY point and line-set files, an Open3D window where a
display exists, an Open3D offscreen PNG where it can render without one, and matplotlib (Agg)
whenever Open3D cannot load (no libusb) or cannot render (no GPU/Vulkan/EGL, as on this project's
CI machine); plus before/after plots of a loop-closed trajectory against ground truth with the
loop edges drawn.

Open3D is imported lazily, only inside the functions that use it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mapping import MapError
from vo.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf")


# ---------------------------------------------------------------------------------------------
# PLY files (binary little-endian for points, ASCII-compatible header; edges for line sets)

def write_ply(path: str | Path, points: np.ndarray, colours: np.ndarray | None = None,
              edges: np.ndarray | None = None) -> Path:
    """A PLY file with ``points`` (N×3), optional ``colours`` (N×3 uint8 or floats in [0, 1])
    and optional ``edges`` (K×2 vertex indices: a line set Open3D's ``read_line_set`` reads)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise MapError("points to export are not finite", path)
    head = ["ply", "format binary_little_endian 1.0", "comment kartvo",
            f"element vertex {len(pts)}", "property double x", "property double y",
            "property double z"]
    dt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if colours is not None:
        c = np.asarray(colours)
        if c.dtype.kind == "f":
            c = np.clip(np.round(c * 255), 0, 255)
        c = c.astype(np.uint8).reshape(-1, 3)
        if len(c) != len(pts):
            raise MapError(f"{len(c)} colours for {len(pts)} points", path)
        head += ["property uchar red", "property uchar green", "property uchar blue"]
        dt += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.zeros(len(pts), dtype=dt)
    rec["x"], rec["y"], rec["z"] = pts.T
    if colours is not None:
        rec["red"], rec["green"], rec["blue"] = c.T
    body = rec.tobytes()
    if edges is not None:
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        if len(e) and (e.min() < 0 or e.max() >= len(pts)):
            raise MapError("a line-set edge refers to a point that does not exist", path)
        head += [f"element edge {len(e)}", "property int vertex1", "property int vertex2"]
        body += e.astype("<i4").tobytes()
    head.append("end_header")
    return atomic_write_bytes(path, ("\n".join(head) + "\n").encode("ascii") + body)


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
              "uint": "<u4", "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1",
              "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
              "float32": "<f4", "float64": "<f8"}


def read_ply_points(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N×3) and colours (N×3 uint8 or None) of a PLY file (ASCII or binary
    little-endian; the vertex element must come first; list properties are not supported)."""
    from vo.fileio import read_user_bytes

    path = Path(path)
    data = read_user_bytes(path, "point file (PLY)", MapError)
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MapError("not a PLY file (no 'ply' magic or no end_header)", path)
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[nl + 1:] if nl >= 0 else b""
    fmt = None
    n = None
    props: list[tuple[str, str]] = []
    in_vertex = False
    for line in header:
        t = line.split()
        if not t:
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) >= 3:
            if n is not None and in_vertex:
                in_vertex = False
                continue
            in_vertex = t[1] == "vertex"
            if in_vertex:
                try:
                    n = int(t[2])
                except ValueError:
                    raise MapError(f"bad vertex count {t[2]!r}", path) from None
            elif n is None:
                raise MapError("the vertex element must come first", path)
        elif t[0] == "property" and in_vertex:
            if t[1] == "list":
                raise MapError("list properties in the vertex element are not supported", path)
            if len(t) < 3 or t[1] not in _PLY_TYPES:
                raise MapError(f"unknown PLY property type in {line!r}", path)
            props.append((t[2], _PLY_TYPES[t[1]]))
    names = [p[0] for p in props]
    if n is None or not {"x", "y", "z"} <= set(names):
        raise MapError("no vertex element with x, y, z", path)
    if fmt == "ascii":
        rows = body.decode("ascii", "replace").split("\n")
        try:
            arr = np.array([[float(v) for v in r.split()[:len(props)]] for r in rows[:n]])
        except ValueError:
            raise MapError("a vertex line is not numeric", path) from None
        if arr.shape != (n, len(props)):
            raise MapError(f"expected {n} vertex lines of {len(props)} values", path)
        col = {nm: arr[:, k] for k, nm in enumerate(names)}
    elif fmt == "binary_little_endian":
        dt = np.dtype(props)
        if len(body) < n * dt.itemsize:
            raise MapError(f"file ends before its {n} vertices", path)
        rec = np.frombuffer(body, dtype=dt, count=n)
        col = {nm: rec[nm] for nm in names}
    else:
        raise MapError(f"unsupported PLY format {fmt!r} (ascii or binary_little_endian)", path)
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1).astype(np.float64)
    if not np.isfinite(xyz).all():
        raise MapError("points are not finite (NaN or inf)", path)
    rgb = None
    if {"red", "green", "blue"} <= set(names):
        rgb = np.stack([col["red"], col["green"], col["blue"]], axis=1).astype(np.uint8)
    return xyz, rgb


def trajectory_lineset(positions: Sequence[np.ndarray], loops: Sequence[np.ndarray] | None = None,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """One point set and edge list for several trajectories (consecutive positions joined) and
    their loop edges (K×2 row indices into the trajectory of the same position in the list)."""
    pts, edges = [], []
    off = 0
    for k, p in enumerate(positions):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        pts.append(p)
        if len(p) > 1:
            edges.append(off + np.c_[np.arange(len(p) - 1), np.arange(1, len(p))])
        if loops is not None and k < len(loops) and loops[k] is not None and len(loops[k]):
            edges.append(off + np.asarray(loops[k], dtype=np.int64).reshape(-1, 2))
        off += len(p)
    return (np.concatenate(pts) if pts else np.zeros((0, 3)),
            np.concatenate(edges) if edges else np.zeros((0, 2), dtype=np.int64))


# ---------------------------------------------------------------------------------------------
# showing and rendering

def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _open3d():
    """The open3d module, or None when it cannot be imported (no libusb-1.0, ...)."""
    try:
        import open3d
    except Exception as e:  # noqa: BLE001 - OSError for a missing libusb, ImportError, ...
        log.info("Open3D unavailable (%s); using matplotlib", e)
        return None
    return open3d


def _o3d_geometries(o3d, trajectories: Sequence[np.ndarray], points: np.ndarray | None,
                    loops: Sequence[np.ndarray] | None):
    geoms = []
    for k, p in enumerate(trajectories):
        pts, edges = trajectory_lineset([p], None if loops is None else [loops[k]]
                                        if k < len(loops) else None)
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(pts),
                                  o3d.utility.Vector2iVector(edges.astype(np.int32)))
        rgb = np.array([int(COLOURS[k % len(COLOURS)][i:i + 2], 16) / 255 for i in (1, 3, 5)])
        ls.colors = o3d.utility.Vector3dVector(np.tile(rgb, (len(edges), 1)))
        geoms.append(ls)
    if points is not None and len(points):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        pc.paint_uniform_color([0.4, 0.4, 0.4])
        geoms.append(pc)
    return geoms


def _render_open3d(o3d, out: Path, trajectories, points, loops, size) -> Path:
    """Offscreen render; raises RuntimeError where Open3D has no renderer (no Vulkan/EGL)."""
    from vo.fileio import atomic_imwrite

    r = o3d.visualization.rendering.OffscreenRenderer(*size)
    mat_l = o3d.visualization.rendering.MaterialRecord()
    mat_l.shader = "unlitLine"
    mat_l.line_width = 2.0
    mat_p = o3d.visualization.rendering.MaterialRecord()
    mat_p.shader = "defaultUnlit"
    mat_p.point_size = 2.0
    allp = np.concatenate([np.asarray(t).reshape(-1, 3) for t in trajectories])
    for k, geo in enumerate(_o3d_geometries(o3d, trajectories, points, loops)):
        r.scene.add_geometry(f"g{k}", geo, mat_l if isinstance(geo, o3d.geometry.LineSet)
                             else mat_p)
    c = allp.mean(axis=0)
    ext = float(np.ptp(allp, axis=0).max()) or 1.0
    r.setup_camera(60.0, c, c + np.array([0.0, -0.8 * ext, 1.2 * ext]), [0.0, 0.0, 1.0])
    img = np.asarray(r.render_to_image())
    return atomic_imwrite(out, img[:, :, ::-1].copy())


def _top_axes(allp: np.ndarray) -> tuple[int, int]:
    """The two axes with the largest spread (when no pose says which way is down)."""
    spread = np.ptp(allp, axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    return int(a), int(b)


def top_axes(poses: np.ndarray) -> tuple[int, int]:
    """The two world axes of a top view: those not along the first camera's down (y) axis
    (KITTI/TUM camera-frame worlds: x-z; the kart's ENU world: x-y)."""
    down = np.abs(np.asarray(poses)[0, :3, 1])
    a, b = sorted(int(i) for i in np.argsort(down)[:2])
    return a, b


def plot_matplotlib(out: Path, trajectories: Sequence[np.ndarray], labels: Sequence[str],
                    points: np.ndarray | None = None, loops: Sequence[np.ndarray] | None = None,
                    title: str = "", axes: tuple[int, int] | None = None) -> Path:
    """A 3-D view and a top view side by side (Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    allp = np.concatenate([np.asarray(t).reshape(-1, 3) for t in trajectories])
    a, b = axes if axes is not None else _top_axes(allp)
    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    if points is not None and len(points):
        sub = points[:: max(1, len(points) // 20000)]
        ax3.scatter(sub[:, 0], sub[:, 1], sub[:, 2], s=0.3, c="0.6", depthshade=False)
        ax2.scatter(sub[:, a], sub[:, b], s=0.3, c="0.7", label=f"{len(points)} points")
    for k, (p, lab) in enumerate(zip(trajectories, labels, strict=True)):
        p = np.asarray(p).reshape(-1, 3)
        col = COLOURS[k % len(COLOURS)]
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=col, lw=1.2, label=lab)
        ax2.plot(p[:, a], p[:, b], color=col, lw=1.2, label=lab)
        if loops is not None and k < len(loops) and loops[k] is not None:
            for n, (i, j) in enumerate(np.asarray(loops[k]).reshape(-1, 2)):
                ax2.plot(p[[i, j], a], p[[i, j], b], color="#ff7f0e", lw=0.8,
                         label="loop edges" if n == 0 else None)
    names = "xyz"
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax2.set_xlabel(names[a])
    ax2.set_ylabel(names[b])
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out)


def _save(fig, out: Path) -> Path:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())


def view(trajectories: Sequence[np.ndarray], labels: Sequence[str],
         points: np.ndarray | None = None, out: str | Path | None = None,
         loops: Sequence[np.ndarray] | None = None, renderer: str = "auto",
         size: tuple[int, int] = (1280, 960), axes: tuple[int, int] | None = None,
         ) -> tuple[str, Path | None]:
    """Show or render. ``out`` None: an Open3D window (needs a display and Open3D). With ``out``:
    Open3D offscreen, else matplotlib. Returns (what was used, file written or None)."""
    if renderer not in ("auto", "open3d", "matplotlib"):
        raise MapError(f"unknown renderer {renderer!r} (auto, open3d, matplotlib)")
    if not trajectories:
        raise MapError("nothing to show")
    o3d = None if renderer == "matplotlib" else _open3d()
    if out is None:
        if o3d is None or not has_display():
            raise MapError("no display (or no Open3D) for a window: give -o OUT.png")
        o3d.visualization.draw_geometries(_o3d_geometries(o3d, trajectories, points, loops),
                                          window_name="kartvo view")
        return "open3d window", None
    out = Path(out)
    if o3d is not None:
        try:
            return "open3d offscreen", _render_open3d(o3d, out, trajectories, points, loops,
                                                      size)
        except Exception as e:  # noqa: BLE001 - no Vulkan/EGL: Open3D cannot render here
            if renderer == "open3d":
                raise MapError(f"Open3D cannot render offscreen here ({e})", out) from None
            log.info("Open3D offscreen rendering failed (%s); using matplotlib", e)
    return "matplotlib", plot_matplotlib(out, trajectories, labels, points, loops, axes=axes)


def plot_before_after(out: str | Path, gt: np.ndarray | None, before: np.ndarray,
                      after: np.ndarray, loops: np.ndarray | None = None,
                      labels: tuple[str, str] = ("VO", "loop-closed"),
                      title: str = "", axes: tuple[int, int] | None = None) -> Path:
    """Top view: ground truth, the trajectory before and after loop closure (each already aligned
    to the ground truth by the caller), loop edges (K×2 row indices) drawn on the after one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = [p for p in (gt, before, after) if p is not None]
    a, b = axes if axes is not None else _top_axes(np.concatenate(series))
    fig, ax = plt.subplots(figsize=(8, 7))
    if gt is not None:
        ax.plot(gt[:, a], gt[:, b], color="k", lw=1.5, label="ground truth")
    ax.plot(before[:, a], before[:, b], color=COLOURS[1], lw=1.0, label=labels[0])
    ax.plot(after[:, a], after[:, b], color=COLOURS[0], lw=1.2, label=labels[1])
    if loops is not None:
        for n, (i, j) in enumerate(np.asarray(loops).reshape(-1, 2)):
            ax.plot(after[[i, j], a], after[[i, j], b], color="#ff7f0e", lw=0.8,
                    label=f"loop edges ({len(loops)})" if n == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("xyz"[a] + " (m)")
    ax.set_ylabel("xyz"[b] + " (m)")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, Path(out))

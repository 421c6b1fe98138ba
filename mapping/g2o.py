"""g2o pose-graph files: read and write :class:`mapping.posegraph.PoseGraph`.

Standard 3-D lines, as g2o and GTSAM's ``writeG2o`` write them::

    VERTEX_SE3:QUAT id x y z qx qy qz qw
    EDGE_SE3:QUAT i j x y z qx qy qz qw  I11 I12 .. I16 I22 .. I66   (upper triangle, 21 values)

The edge measures ``inv(T_i) @ T_j``; its information is in g2o order (translation, rotation).
Monocular (Sim(3)) graphs use this project's variant, one more value for the scale::

    VERTEX_SIM3:QUAT id x y z qx qy qz qw s        (camera-to-world [s R, t; 0, 1])
    EDGE_SIM3:QUAT i j x y z qx qy qz qw s  I11 .. I77   (28 values: translation, rotation,
                                                        log-scale)

Edges between consecutive vertex ids are odometry; any other edge is a loop (it gets the robust
kernel), unless a comment line ``# kartvo odometry i j`` (which this writer adds for such edges,
e.g. covisibility edges of a keyframe graph; g2o and GTSAM skip comments) marks it as odometry.
Position priors (a geo-tagged map's positions, see :func:`mapping.closure.anchored`) are g2o's
``EdgeSE3XYZPrior`` lines, with the identity offset parameter they refer to written once::

    PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1
    EDGE_SE3_XYZ_PRIOR id 0 x y z  I11 I12 I13 I22 I23 I33     (world position, information)

(in Sim(3) files too: the prior is on the vertex's world position ``t``). The reader takes
isotropic information only (``1 / sigma^2`` on the diagonal), the form the graphs carry.
``FIX id`` lines are accepted (the smallest vertex id is the gauge anyway); ``#`` starts
a comment. Anything else — 2-D types, unknown tags, wrong value counts, NaN, edges to missing
vertices, non-positive-definite information, disconnected graphs — is a :class:`MapError` naming
the file and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapping import MapError
from mapping.posegraph import PoseGraph
from vo.fileio import atomic_write_text
from vo.trajectory import quat_to_rot, rot_to_quat

_VERTEX = {"VERTEX_SE3:QUAT": False, "VERTEX_SIM3:QUAT": True}
_EDGE = {"EDGE_SE3:QUAT": False, "EDGE_SIM3:QUAT": True}
_PRIOR = "EDGE_SE3_XYZ_PRIOR"
_OFFSET = "PARAMS_SE3OFFSET"
_KNOWN_2D = ("VERTEX_SE2", "EDGE_SE2", "VERTEX_XY", "EDGE_SE2_XY", "VERTEX_SIM3:EXPMAP",
             "EDGE_SIM3:EXPMAP", "VERTEX_TRACKXYZ", "EDGE_SE3_TRACKXYZ")


def _perm(d: int) -> np.ndarray:
    """Index map g2o order (t, r[, s]) -> GTSAM tangent order (r, t[, s])."""
    return np.array([3, 4, 5, 0, 1, 2] + ([6] if d == 7 else []))


def _upper_to_full(vals: list[float], d: int) -> np.ndarray:
    M = np.zeros((d, d))
    iu = np.triu_indices(d)
    M[iu] = vals
    M.T[iu] = vals
    return M


def _floats(tokens: list[str], path: Path, lineno: int) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise MapError(f"line {lineno}: not a number in {' '.join(tokens)[:60]!r}", path) from None


def _id(token: str, path: Path, lineno: int) -> int:
    try:
        i = int(token)
    except ValueError:
        i = -1
    if i < 0:
        raise MapError(f"line {lineno}: vertex id {token[:20]!r} is not a non-negative integer",
                       path)
    return i


def _pose(vals: list[float], path: Path, lineno: int) -> np.ndarray:
    t = np.asarray(vals[:3])
    q = np.asarray(vals[3:7])          # qx qy qz qw
    if not (np.isfinite(t).all() and np.isfinite(q).all()):
        raise MapError(f"line {lineno}: pose is not finite (NaN or inf)", path)
    nq = float(np.linalg.norm(q))
    if not 0.5 < nq < 2.0:
        raise MapError(f"line {lineno}: quaternion norm {nq:.3g} is not ~1", path)
    T = np.eye(4)
    T[:3, :3] = quat_to_rot((q / nq)[None])[0]
    T[:3, 3] = t
    return T


def read_g2o(path: str | Path) -> PoseGraph:
    """Read a 3-D g2o file (SE(3) or this project's Sim(3) variant; not both in one file)."""
    from vo.fileio import read_user_text

    path = Path(path)
    text = read_user_text(path, "g2o graph file", MapError)
    kinds: set[bool] = set()
    vid: dict[int, int] = {}
    vposes: list[np.ndarray] = []
    vscales: list[float] = []
    edges: list[tuple[int, int, np.ndarray, float, np.ndarray, int]] = []
    marked: set[tuple[int, int]] = set()
    priors: list[tuple[int, list[float], float, int]] = []
    offsets: set[int] = set()
    for lineno, raw in enumerate(text.splitlines(), 1):
        if raw.startswith("# kartvo odometry "):
            t = raw.split()
            if len(t) == 5 and t[3].isdigit() and t[4].isdigit():
                marked.add((int(t[3]), int(t[4])))
            continue
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        tag = tok[0]
        if tag in _VERTEX:
            sim3 = _VERTEX[tag]
            need = 1 + 7 + (1 if sim3 else 0)
            if len(tok) - 1 != need:
                raise MapError(f"line {lineno}: {tag} needs {need} values, got {len(tok) - 1}",
                               path)
            kinds.add(sim3)
            i = _id(tok[1], path, lineno)
            vals = [float(i)] + _floats(tok[2:], path, lineno)
            if i in vid:
                raise MapError(f"line {lineno}: vertex {i} defined twice", path)
            vid[i] = len(vposes)
            vposes.append(_pose(vals[1:8], path, lineno))
            s = vals[8] if sim3 else 1.0
            if not (np.isfinite(s) and s > 0):
                raise MapError(f"line {lineno}: vertex scale {s!r} must be positive", path)
            vscales.append(s)
        elif tag in _EDGE:
            sim3 = _EDGE[tag]
            d = 7 if sim3 else 6
            need = 2 + 7 + (1 if sim3 else 0) + d * (d + 1) // 2
            if len(tok) - 1 != need:
                raise MapError(f"line {lineno}: {tag} needs {need} values, got {len(tok) - 1}",
                               path)
            kinds.add(sim3)
            a, b = _id(tok[1], path, lineno), _id(tok[2], path, lineno)
            vals = [float(a), float(b)] + _floats(tok[3:], path, lineno)
            if not all(np.isfinite(vals)):
                raise MapError(f"line {lineno}: edge values are not finite (NaN or inf)", path)
            T = _pose(vals[2:9], path, lineno)
            off = 9
            s = 1.0
            if sim3:
                s = vals[9]
                off = 10
                if not s > 0:
                    raise MapError(f"line {lineno}: edge scale {s!r} must be positive", path)
            info = _upper_to_full(vals[off:], d)
            p = _perm(d)
            edges.append((a, b, T, s, info[np.ix_(p, p)], lineno))
        elif tag == _OFFSET:
            if len(tok) - 1 != 8:
                raise MapError(f"line {lineno}: {tag} needs 8 values, got {len(tok) - 1}", path)
            off = _floats(tok[2:], path, lineno)
            if not np.allclose(off, [0, 0, 0, 0, 0, 0, 1], atol=1e-9):
                raise MapError(f"line {lineno}: only the identity {tag} is supported (a prior "
                               "on the camera's own position)", path)
            offsets.add(_id(tok[1], path, lineno))
        elif tag == _PRIOR:
            if len(tok) - 1 != 11:
                raise MapError(f"line {lineno}: {tag} needs 11 values, got {len(tok) - 1}",
                               path)
            v, par = _id(tok[1], path, lineno), _id(tok[2], path, lineno)
            vals = _floats(tok[3:], path, lineno)
            if not all(np.isfinite(vals)):
                raise MapError(f"line {lineno}: prior values are not finite (NaN or inf)", path)
            info = _upper_to_full(vals[3:], 3)
            w = info[0, 0]
            if not (w > 0 and np.allclose(info, w * np.eye(3), rtol=1e-6, atol=0.0)):
                raise MapError(f"line {lineno}: {tag} information must be isotropic (equal "
                               "positive diagonal, zero off-diagonal)", path)
            if par not in offsets:
                raise MapError(f"line {lineno}: {tag} refers to parameter {par}, which no "
                               f"earlier {_OFFSET} line defines", path)
            priors.append((v, vals[:3], float(1.0 / np.sqrt(w)), lineno))
        elif tag == "FIX":
            continue
        elif tag.startswith(("VERTEX", "EDGE")) or tag in _KNOWN_2D:
            raise MapError(f"line {lineno}: unsupported type {tag} (this reader takes "
                           f"{', '.join(list(_VERTEX) + list(_EDGE))})", path)
        else:
            raise MapError(f"line {lineno}: unknown line type {tag[:40]!r}", path)
    if not vposes:
        raise MapError("no vertices in the graph file", path)
    if len(kinds) > 1:
        raise MapError("the file mixes SE3 and SIM3 lines", path)
    sim3 = kinds.pop()
    # vertices in id order: the smallest id is vertex 0 (the gauge) and KITTI output is id order
    ids = np.array(sorted(vid), dtype=np.int64)
    row = {int(i): r for r, i in enumerate(ids)}
    order = [vid[int(i)] for i in ids]
    poses = np.asarray(vposes)[order]
    scales = np.asarray(vscales)[order]
    d = 7 if sim3 else 6
    e = len(edges)
    ei = np.zeros(e, dtype=np.int64)
    ej = np.zeros(e, dtype=np.int64)
    eT = np.zeros((e, 4, 4))
    es = np.ones(e)
    einfo = np.zeros((e, d, d))
    eloop = np.zeros(e, dtype=bool)
    for k, (a, b, T, s, info, lineno) in enumerate(edges):
        for v in (a, b):
            if v not in row:
                raise MapError(f"line {lineno}: edge {a}-{b} refers to vertex {v}, which the "
                               "file does not define", path)
        ei[k], ej[k], eT[k], es[k], einfo[k] = row[a], row[b], T, s, info
        eloop[k] = abs(a - b) != 1 and (a, b) not in marked
    for v, _, _, lineno in priors:
        if v not in row:
            raise MapError(f"line {lineno}: position prior on vertex {v}, which the file does "
                           "not define", path)
    pi = np.array([row[v] for v, _, _, _ in priors], dtype=np.int64)
    pxyz = np.array([x for _, x, _, _ in priors], dtype=np.float64).reshape(-1, 3)
    psig = np.array([sg for _, _, sg, _ in priors], dtype=np.float64)
    try:
        return PoseGraph(ids=ids, poses=poses, scales=scales, edge_i=ei, edge_j=ej, edge_T=eT,
                         edge_s=es, edge_info=einfo, edge_loop=eloop, sim3=sim3,
                         prior_i=pi, prior_xyz=pxyz, prior_sigma=psig)
    except MapError as e:                    # the same check, with the file's name
        raise MapError(e.message, path) from None


def _fmt(x: float) -> str:
    return f"{x:.9g}"


def write_g2o(path: str | Path, g: PoseGraph, poses: np.ndarray | None = None,
              scales: np.ndarray | None = None) -> Path:
    """Write ``g`` (with vertex values ``poses``/``scales``, default the graph's own) atomically.
    SE(3) graphs come out in the standard format GTSAM's ``readG2o`` reads."""
    poses = g.poses if poses is None else poses
    scales = g.scales if scales is None else scales
    vtag = "VERTEX_SIM3:QUAT" if g.sim3 else "VERTEX_SE3:QUAT"
    etag = "EDGE_SIM3:QUAT" if g.sim3 else "EDGE_SE3:QUAT"
    d = 7 if g.sim3 else 6
    inv = np.argsort(_perm(d))       # GTSAM order -> g2o order
    iu = np.triu_indices(d)
    lines = []
    q = rot_to_quat(poses[:, :3, :3])
    for k in range(len(g.ids)):
        vals = [*poses[k, :3, 3], *q[k]]
        if g.sim3:
            vals.append(scales[k])
        lines.append(f"{vtag} {int(g.ids[k])} " + " ".join(_fmt(v) for v in vals))
    qe = rot_to_quat(g.edge_T[:, :3, :3]) if len(g.edge_i) else np.zeros((0, 4))
    for k in range(len(g.edge_i)):
        vals = [*g.edge_T[k, :3, 3], *qe[k]]
        if g.sim3:
            vals.append(g.edge_s[k])
        info = g.edge_info[k][np.ix_(inv, inv)]
        vals.extend(info[iu])
        a, b = int(g.ids[g.edge_i[k]]), int(g.ids[g.edge_j[k]])
        if not g.edge_loop[k] and abs(a - b) != 1:
            lines.append(f"# kartvo odometry {a} {b}")
        elif g.edge_loop[k] and abs(a - b) == 1:
            raise MapError(f"loop edge {a}-{b} joins consecutive ids: g2o files cannot mark it",
                           path)
        lines.append(f"{etag} {a} {b} " + " ".join(_fmt(v) for v in vals))
    if len(g.prior_i):
        lines.append(f"{_OFFSET} 0 0 0 0 0 0 0 1")
        for v, xyz, sig in zip(g.prior_i, g.prior_xyz, g.prior_sigma, strict=True):
            w = 1.0 / (float(sig) * float(sig))
            vals = [*xyz, w, 0.0, 0.0, w, 0.0, w]
            lines.append(f"{_PRIOR} {int(g.ids[v])} 0 " + " ".join(_fmt(x) for x in vals))
    return atomic_write_text(path, "\n".join(lines) + "\n")

"""Incremental (live) pose-graph optimisation with GTSAM's ISAM2: vertices added one by one with
their odometry edge, loops as they are verified, the estimate available after every update.
:func:`run_isam2` feeds a whole :class:`mapping.posegraph.PoseGraph` this way (``optimise(g,
method="isam2")``), which is how the tests compare it with the batch solve."""

from __future__ import annotations

import numpy as np

from mapping import MapError
from mapping.config import MapConfig
from mapping.posegraph import (
    PoseGraph,
    _between,
    _gtsam,
    _noise,
    _prior,
    _robust,
    _sim3_dim,
    _values,
    build_factor_graph,
    information,
    to_gtsam_value,
)


class IncrementalPoseGraph:
    """ISAM2 over a growing graph: add each new vertex with its odometry edge, loops as they are
    verified; :meth:`estimate` gives the current solution. Loops carry the robust kernel."""

    def __init__(self, sim3: bool, cfg: MapConfig | None = None, robust: str | None = None,
                 ) -> None:
        gtsam = _gtsam()
        self.cfg = cfg or MapConfig()
        self.sim3 = sim3
        self.kind = self.cfg.robust if robust is None else robust
        if self.kind == "gnc":      # GNC is a batch method; live runs use Cauchy
            self.kind = "cauchy"
        self.k = self.cfg.cauchy_k(_sim3_dim(sim3))
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(params)
        self.n = 0
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self.iterations = 0

    def add_vertex(self, pose: np.ndarray, scale: float = 1.0, odom_T: np.ndarray | None = None,
                   odom_s: float = 1.0, info: np.ndarray | None = None) -> int:
        """Add vertex ``self.n`` at the initial ``pose``; its odometry edge from the previous
        vertex measures ``odom_T`` (default: the relative motion of the initial poses)."""
        v = self.n
        self._values.insert(v, to_gtsam_value(pose, scale, self.sim3))
        if v == 0:
            self._graph.add(_prior(0, pose, scale, self.sim3))
        else:
            if odom_T is None:
                raise MapError("odometry edge needed for every vertex after the first")
            if info is None:
                info = information(np.deg2rad(self.cfg.odom_sigma_rot_deg),
                                   self.cfg.odom_sigma_trans,
                                   self.cfg.odom_sigma_log_scale if self.sim3 else None)
            self._graph.add(_between(v - 1, v, odom_T, odom_s, _noise(info), self.sim3))
        self.n += 1
        return v

    def add_edge(self, i: int, j: int, T: np.ndarray, s: float, info: np.ndarray,
                 loop: bool = True) -> None:
        noise = _noise(info)
        if loop:
            noise = _robust(noise, self.kind, self.k)
        self._graph.add(_between(i, j, T, s, noise, self.sim3))

    def update(self, extra_iterations: int = 0) -> None:
        gtsam = _gtsam()
        self.isam.update(self._graph, self._values)
        for _ in range(extra_iterations):
            self.isam.update()
        self.iterations += 1 + extra_iterations
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()

    def estimate(self):
        return self.isam.calculateEstimate()


def run_isam2(g: PoseGraph, kind: str, k: float) -> tuple:
    """Feed ``g`` to ISAM2 vertex by vertex (edges once both ends exist), as a live run would."""
    inc = IncrementalPoseGraph(g.sim3, robust=kind)
    inc.k = k
    hi = np.maximum(g.edge_i, g.edge_j)
    order = np.argsort(hi, kind="stable")
    pos = 0
    n = len(g.ids)
    batch = build_factor_graph(g, kind if kind != "gnc" else "cauchy", k)
    err0 = batch.error(_values(g))
    for v in range(n):
        inc._values.insert(v, to_gtsam_value(g.poses[v], float(g.scales[v]), g.sim3))
        if v == 0:
            inc._graph.add(_prior(0, g.poses[0], float(g.scales[0]), g.sim3))
        inc.n += 1
        while pos < len(order) and hi[order[pos]] <= v:
            e = int(order[pos])
            inc.add_edge(int(g.edge_i[e]), int(g.edge_j[e]), g.edge_T[e], float(g.edge_s[e]),
                         g.edge_info[e], loop=bool(g.edge_loop[e]))
            pos += 1
        inc.update(extra_iterations=2 if g.edge_loop[order[max(pos - 1, 0)]] else 0)
    inc.update(extra_iterations=3)
    values = inc.estimate()
    return values, inc.iterations, err0, batch.error(values)

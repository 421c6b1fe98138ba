"""Settings of the mapping layer (pose graphs, loop closure, offline reconstruction, 3-D view).

One frozen dataclass, ``MapConfig``; each default names where it comes from. Loadable from a
TOML/YAML mapping with :meth:`MapConfig.from_mapping` (unknown keys are an error).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from mapping import MapError

# 95 % quantiles of the chi-square distribution by degrees of freedom (scipy.stats.chi2.ppf(0.95,
# d); a table, because importing scipy.stats costs ~1 s of CPU at start-up)
CHI2_95 = {1: 3.841459, 2: 5.991465, 3: 7.814728, 4: 9.487729, 5: 11.070498, 6: 12.591587,
           7: 14.067140, 8: 15.507313}


@dataclass(frozen=True)
class MapConfig:
    # --- pose graph -------------------------------------------------------------------------
    # Robust kernel on loop factors. Cauchy, not Huber: issue 11 / DESIGN.md "facts checked" — on
    # the real KITTI 00 graph with wrong loops a Cauchy kernel kept the solution, Huber did not
    # (measured again in tests/mapping/test_posegraph_kitti.py).
    robust: str = "cauchy"                 # cauchy | huber | none | gnc
    # Cauchy scale on the whitened residual norm: the square root of the 95 % chi-square quantile
    # for the factor's dimension (6 for SE(3), 7 for Sim(3)) — a loop that fits its noise model
    # keeps weight > 0.5; the same 95 % chi-square gating ORB-SLAM uses for its outlier tests.
    # None = that quantile; a number overrides it.
    robust_k: float | None = None
    # A loop counts as down-weighted when its final kernel weight is below this (weight 0.5 is
    # where the whitened residual equals k, i.e. the loop lies outside its 95 % gate).
    downweight_below: float = 0.5
    # After the robust solve, drop the loops left outside their gate and solve again (a Cauchy
    # kernel lets each wrong loop still pull with ~k^2/r; KITTI 00 with 50 % wrong loops: ATE
    # 4.6 m with one pass, see tests/mapping/test_posegraph_kitti.py for the two-pass figure).
    reject_downweighted: bool = True
    # Levenberg-Marquardt stop rules: GTSAM's defaults (relative error 1e-5, 100 iterations).
    lm_max_iterations: int = 100
    lm_relative_error_tol: float = 1e-5
    # Elimination ordering: COLAMD | METIS | auto. auto = METIS (nested dissection) when the loop
    # edges number at least a tenth of the vertices (many loops tying far parts of the chain: less
    # fill), COLAMD otherwise (chain-like graphs). Measured, 5 solves each, CPU s: KITTI 00 graph
    # (4541 poses, 164 loops = 3.6 %) COLAMD 0.58 vs METIS 0.72; laps-5000 bench graph (991 loops =
    # 20 %) METIS 1.20 vs COLAMD 1.31 (elimination alone 0.065 vs 0.078 s). A two-graph rule.
    lm_ordering: str = "auto"
    # Gauss-Newton steps while they lower the error, LM only from the first one that does not
    # (mapping.posegraph._lm). Laps-5000 bench graph: same error to 7 digits, 0.78-0.81 s
    # instead of LM's 0.92-1.20 s CPU in one run at load ~5.
    lm_gauss_newton_steps: bool = True
    # The rejection pass's first solve stops once the set of loops outside their gate is the same
    # two iterations in a row and the error falls by less than this fraction per iteration (the
    # second solve converges to GTSAM's tolerance anyway). Laps-5000 bench graph: that set is
    # final from iteration 6 of 9, when the error falls by 6e-4 per iteration.
    reject_settle_tol: float = 1e-3
    # Information of odometry / loop factors when the caller gives none (1-sigma values). Rotation
    # 0.15 deg and 2 cm per step are the drift figures issue 11 uses for the KITTI 00 graph; a
    # verified loop is trusted like five odometry steps (sqrt(5) larger sigma is the practice of
    # ORB-SLAM's essential graph giving loop and odometry edges equal weight, loosened a little
    # because a loop's relative pose comes from one PnP/Sim(3) fit, not a tracked map).
    odom_sigma_rot_deg: float = 0.15
    odom_sigma_trans: float = 0.02
    # Sim(3) scale drift per keyframe step: 0.5 % (the UTrack demo run's loops measure 2-6 %
    # scale change over ~125 keyframes, i.e. ~0.4 % per step as a random walk)
    odom_sigma_log_scale: float = 0.005
    loop_sigma_factor: float = 2.236
    # --- VO keyframe graphs (mapping.closure) ------------------------------------------------
    # Odometry edges between keyframes: the VO's relative pose, rotation sigma and a translation
    # sigma relative to the edge's length (a monocular map has no unit); loop edges: translation
    # sigma in units of the median keyframe step. Measured against ground truth on the rendered
    # UTrack two-lap demo recording (SIFT+BF, 256 keyframes): consecutive-keyframe rotation error
    # median 0.035 deg (p90 0.092), translation direction error median 0.52 deg (~0.9 % of the
    # step); verified loops: rotation error median 0.037 deg (p90 0.092), translation ~1-2 % of a
    # keyframe step. Loops get twice those (one fit each, not a tracked map). Sim(3) ATE there
    # 0.386 m -> 0.091 m with these, 0.103 m with 6-10x looser sigmas (so not a sharp optimum).
    vo_sigma_rot_deg: float = 0.05
    vo_sigma_trans_rel: float = 0.01
    loop_sigma_rot_deg: float = 0.1
    loop_sigma_trans_rel: float = 0.05
    loop_sigma_log_scale: float = 0.05
    # each keyframe is also joined to this many of its covisible keyframes (ORB-SLAM's essential
    # graph keeps the strong covisibility edges; a few suffice to stiffen a chain)
    covisible_edges: int = 3
    # With ``kartvo odometry --map MAP --loop-closure`` the map's verified keyframe positions
    # enter the graph as position priors (mapping.closure.anchored), so the optimised
    # trajectory is held to the map between loops too (the issue's "optional position priors
    # from a geo-tagged map"); False: the graph alone, fitted to the map's frame afterwards.
    map_priors: bool = True
    # --- loop candidates (mapping.loops) ---------------------------------------------------
    # Keyframes closer than this in time are never loop candidates (ORB-SLAM skips covisible
    # keyframes; a time window does the same for a kart that drives on: 10 s is ~1/3 of a UTrack lap
    # at the renderer's default speed, notes/SIM.md).
    loop_min_separation_s: float = 10.0
    loop_top_k: int = 3                    # candidates verified per keyframe (DBoW2/ORB-SLAM: 3)
    # Geometric verification: essential-matrix inliers and shared triangulated points
    # (ORB-SLAM2 needs >= 20 Sim(3) inliers and >= 40 after projection search; we need both).
    loop_min_matches: int = 40
    loop_min_inliers: int = 30
    loop_min_points: int = 20
    loop_max_reproj_px: float = 3.0
    ratio: float = 0.7                     # Lowe ratio test; the thesis' 0.7 (vo.config)
    # Descriptors the run's own loop vocabulary is trained on (100 per keyframe, at most this
    # many): k-means cost grows with it; 64 words need far fewer.
    loop_vocab_samples: int = 50_000
    # --- offline bundle adjustment ---------------------------------------------------------
    ba_huber_px: float = 2.0               # Huber on reprojection (ORB-SLAM: sqrt(5.991) px)
    ba_max_nfev: int = 30                  # LM iterations of the second (final) pass
    # The first pass only has to bring the map close enough to tell the outlying observations;
    # the second pass starts from it. (Measured on the rendered two-lap runs, see
    # bench/offline_bench.py.)
    ba_first_pass_iterations: int = 3
    ba_ordering: str = "COLAMD"            # GTSAM elimination ordering (COLAMD | METIS)
    ba_outlier_px: float = 4.0             # dropped before the second pass (vo.ba: 4 px too)
    ba_min_obs: int = 2
    # --- the VO of ``kartvo odometry --offline`` (mapping.offline.offline_vo_config) --------
    # A cheaper front end for --offline, whose drift the loop closure + global BA remove: fewer
    # SIFT features (the detector's pool is 2.5x this) detected on a smaller image (about this
    # many px wide; online vo.config.SIFT_DETECT_WIDTH = 640), unless the user sets
    # vo.n_features / vo.detect_scale. None = the VO's own value (the default: off).
    # Measured with 700 and 552 (bench/offline_bench.py docstring): 0.64-0.73x the CPU of the VO
    # defaults (kitti06, 4 alternating pairs), renders 0.010-0.035 % of the path (<= 0.1 %);
    # but on kitti06 worse: --frames S:51 for S = 0, 2, 4 x detect width -12/0/+13 px, offline
    # Sim(3) ATE median 0.033 m (0.016-0.042) against the defaults' 0.023 m (0.019-0.040,
    # widths 630/640/650), and 0-50 itself 0.026 m (issue: 0.024); 1000 features at 552 px
    # median 0.027 m. Hence off by default.
    offline_n_features: int | None = None
    offline_detect_width: int | None = None

    def cauchy_k(self, dim: int) -> float:
        """The Cauchy scale for a factor of dimension ``dim`` (see ``robust_k``)."""
        if self.robust_k is not None:
            return float(self.robust_k)
        return CHI2_95[dim] ** 0.5

    def __post_init__(self) -> None:
        if self.robust not in ("cauchy", "huber", "none", "gnc"):
            raise MapError(f"robust must be cauchy|huber|none|gnc, got {self.robust!r}")
        for name in ("odom_sigma_rot_deg", "odom_sigma_trans", "odom_sigma_log_scale",
                     "loop_sigma_factor", "loop_min_separation_s", "loop_max_reproj_px"):
            v = getattr(self, name)
            if not v > 0:
                raise MapError(f"{name} must be > 0, got {v!r}")
        if self.ba_ordering not in ("COLAMD", "METIS"):
            raise MapError(f"ba_ordering must be COLAMD|METIS, got {self.ba_ordering!r}")
        if self.lm_ordering not in ("COLAMD", "METIS", "auto"):
            raise MapError(f"lm_ordering must be COLAMD|METIS|auto, got {self.lm_ordering!r}")
        if not 0 <= self.reject_settle_tol < 1:
            raise MapError(f"reject_settle_tol must be in [0, 1), got {self.reject_settle_tol!r}")
        if self.robust_k is not None and not self.robust_k > 0:
            raise MapError(f"robust_k must be > 0, got {self.robust_k!r}")
        if not 0 < self.ratio < 1:
            raise MapError(f"ratio must be in (0, 1), got {self.ratio!r}")
        if self.offline_n_features is not None and not self.offline_n_features >= 50:
            raise MapError(f"offline_n_features must be >= 50, got {self.offline_n_features!r}")
        if self.offline_detect_width is not None and not 64 <= self.offline_detect_width:
            raise MapError(f"offline_detect_width must be >= 64 px, got "
                           f"{self.offline_detect_width!r}")

    @classmethod
    def from_mapping(cls, values: dict[str, Any], path: str | None = None) -> MapConfig:
        names = {f.name for f in fields(cls)}
        bad = sorted(set(values) - names)
        if bad:
            raise MapError(f"unknown MapConfig keys: {', '.join(bad)}", path)
        return replace(cls(), **values)

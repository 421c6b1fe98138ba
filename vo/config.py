"""``VOConfig``: every setting of the monocular VO pipeline, with defaults and their sources.

Commands read it through :mod:`vo.settings` (section ``[vo]`` of ``--config FILE.toml``,
``--set vo.key=value``); :meth:`VOConfig.from_toml` reads one file the same way and
:meth:`VOConfig.replace` overrides single values. Wrong types, unknown keys and out-of-range
values raise :class:`vo.errors.VOError` naming the setting (and the file).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from vo.errors import VOError

FEATURE_TYPES = ("orb", "sift", "rootsift")
MATCHER_TYPES = ("bf", "flann", "klt")
ESSENTIAL_METHODS = ("magsac", "ransac")
SIFT_DETECT_WIDTH = 640


@dataclass(frozen=True)
class VOConfig:
    # ---- features -------------------------------------------------------------------------
    features: str = "sift"            # orb | sift | rootsift
    # Spread beats many (seed study): ~1000 features bucketed on a grid were as accurate as 3000
    # unbucketed ones and ~3x cheaper to match.
    n_features: int = 1000
    grid_rows: int = 4                # grid for the per-cell feature budget
    grid_cols: int = 8
    # SIFT is detected on a reduced image about SIFT_DETECT_WIDTH px wide (never below half
    # size): its first octave is then about the full-size image (as with Lowe's "no doubling"
    # variant), 3-4x faster than full size at the same trajectory accuracy on kitti06 (1226 px
    # -> 0.52); matches are then refined to sub-pixel on the full image (``refine_matches``).
    # At 848 px (the kart) 0.75 keeps enough texture (synthetic 200-frame run: ATE 0.27 m vs
    # 0.78 m at 0.5). ``None`` = that rule for sift/rootsift, 1.0 for orb.
    detect_scale: float | None = None
    orb_fast_threshold: int = 12
    orb_levels: int = 4               # fewer levels: fewer coarse, poorly localised corners
    # ---- correspondences --------------------------------------------------------------------
    matcher: str = "bf"               # bf | flann | klt
    ratio: float = 0.7                # Lowe ratio test; seed study value 0.7, settable 0.5-0.95
    mutual: bool = False              # also require the reverse best match
    # Descriptor matches are refined to sub-pixel by aligning the keyframe patch (1 KLT level);
    # this recovers the accuracy lost by detecting SIFT on the half-size image.
    refine_matches: bool = True
    refine_window: int = 11
    refine_fb_max_px: float = 1.0     # forward-backward check of the refinement
    # KLT tracks kept alive (topped up at each keyframe), 11 px windows, 10 LK iterations, no
    # forward-backward pass: outliers are removed by PnP RANSAC (mapped tracks) and the epipolar
    # gate below (unmapped ones) instead. Measured against 1000 tracks / 15 px / 30 iterations /
    # FB check: LK ~4x cheaper; Sim(3) ATE kitti06 0.032 vs 0.019 m (848x480: 0.063 vs 0.049),
    # TUM fr1/rpy rotation RPE(10) 1.44 vs 1.87 deg, rendered kart runs (6 sequences, 10-30
    # frames/s) 0.06-1.14 % vs 0.10-0.95 % of the path: the same band.
    klt_features: int = 700
    klt_window: int = 11              # KLT window (px), pyramid levels, iterations per level
    # 4 pyramid levels (was 3): at 10 frames/s on the kart (0.4 m per frame) the near road flows
    # 25-90 px, beyond what 3 levels of an 11 px window follow. Two-lap rendered recordings
    # (bench/vo_restart_bench.py, ORB+KLT), Sim(3) ATE % of the path: 10 frames/s seeds 21-24
    # 1.31 1.60 1.42 0.31 -> 0.16 0.60 0.47 0.30 %, 30 frames/s UTrack seed 28 0.31 -> 0.24 %;
    # kitti06 starts 0-9 median 0.0335 -> 0.026 m (range 0.022-0.047 -> 0.016-0.061).
    klt_levels: int = 4
    klt_max_iter: int = 10
    klt_fb_max_px: float = 0.0        # forward-backward check threshold (0 = no backward pass)
    # Tracks without a map point must agree with the epipolar geometry of the PnP pose to the
    # keyframe within this many pixels (Sampson distance; 0 = off).
    klt_epipolar_px: float = 2.0
    klt_min_tracks: int = 300         # re-detect (new keyframe) below this many live tracks
    # ---- relative pose ------------------------------------------------------------------------
    essential_method: str = "magsac"  # magsac (cv2.USAC_MAGSAC) | ransac
    essential_threshold_px: float = 1.0
    essential_prob: float = 0.999
    min_inliers: int = 30             # fewer = degenerate frame
    # Parallax is the rotation-compensated median flow, as an angle so that it means the same
    # at any resolution (1 deg = 12 px on KITTI, 10 px on the 848x480 kart camera).
    init_parallax_deg: float = 1.0    # needed to start the map
    # ... or this much when the first keyframe is leaving the view (else the map would restart
    # from the current frame, and the frames so far keep no translation: kitti06 from frame 3
    # with frames dropped, median parallax 11.8 and 12.3 px against 12.3 needed, ATE 0.87 m)
    init_parallax_fading_deg: float = 0.5
    # ---- map, PnP, keyframes ------------------------------------------------------------------
    # After PnP, the window's map points are projected and matched within this radius (0 = off).
    search_radius_px: float = 10.0
    # ... the points of this many last keyframes (at least ba_window and 3; 0 = those, the
    # local map before this setting existed, identical for any ba_window): 20 instead of the
    # default's 7 (with recover_min_points 8): six clips through s29's hedge bend, scale
    # after/before mean |log| 0.32 -> 0.14 (30 keyframes: 0.49), but the whole s29 run 2.155 ->
    # 3.48 % of the path, so off (notes/helpers/vo_spreads.md).
    local_map_keyframes: int = 0
    # That search may also take features matched to the keyframe without a map point: an older
    # map point whose track broke is then linked (kept, with one more observation) instead of
    # triangulated again as a duplicate, if it reprojects onto the keyframe's feature as well.
    # Few are linked (kitti06: 14 points in 51 frames; ~1 extra 3D-2D match per frame), so each
    # single run moves by chance; over many runs the Sim(3) ATE of SIFT+BF improved: kitti06
    # start offsets 0-9 median 0.027 -> 0.020 m, kitti06 with irregular frame drops (10 runs)
    # 0.036 -> 0.027 m, rendered kart runs (seeds 5 and 14 at 10/15 frames/s) 0.23 -> 0.11 %
    # and 1.32 -> 0.76 %, five 30 frames/s runs mean 0.32 -> 0.21 % of the path (3 of 5
    # better). ORB is chaotic either way (0.05-0.26 m over kitti06 start offsets). With a
    # camera height the metric result got worse: five 30 frames/s kart runs, SE(3) ATE mean
    # 0.19 -> 0.30 % of the path (a Gaussian-weighted median of the plane scales instead of
    # their mean: 0.23 %); so ``None`` means: on, except when camera_height is set.
    fuse_points: bool | None = None
    pnp_threshold_px: float = 2.0
    pnp_iterations: int = 100
    min_pnp_points: int = 20
    kf_min_tracked_ratio: float = 0.6   # new keyframe when fewer of the keyframe's points track
    kf_min_points: int = 120            # ... or fewer than this many map points are seen
    kf_parallax_deg: float = 2.4        # ... or the parallax since the keyframe exceeds this
    kf_max_gap: int = 15                # ... or this many frames passed
    # The point-count and gap rules only fire once the parallax since the keyframe reaches
    # kf_min_parallax_deg: at 30 fps on the kart (6.7 cm between frames) a keyframe per frame
    # triangulates almost nothing from the tiny baselines and the map starves (1510 keyframes of
    # 1524 frames, ATE 12-15 %); gated, 150 frames: 17 keyframes, ATE 0.13 % of the path. Frames
    # in between are tracked against the map by PnP. 0.3 deg keeps KITTI ORB+BF at 0.08 m
    # (1.0 deg: 0.35 m, 0.5 deg: 0.145 m). Below kf_critical_points seen map points a keyframe
    # is made regardless (tracking about to fail).
    kf_min_parallax_deg: float = 0.3
    kf_critical_points: int = 40
    # Thin map (fewer than kf_min_points seen map points, e.g. 20-40 at s29's hedge bend at
    # 30 frames/s, where every frame became a keyframe 0.13 m from the last): the point-count
    # rules wait for this much parallax instead (0 = off), and the critical rule fires without
    # it only below kf_thin_critical_points. Measured (bench/vo_restart_bench.py, Sim(3) ATE %
    # of the path): s29 SIFT+BF 2.155 -> 0.171 (0.6 deg), 0.515 (1.0); ORB+KLT 0.254 -> 0.234
    # (0.6), 0.137 (1.0). kitti06 drop protocol: 0.6 changes none of the 30 runs; 1.0 makes
    # them worse (paired log-ATE +0.31 +- 0.10, ratio 1.72x). With 0.6 the other six cached
    # renders: SIFT+BF 0.260 0.131 0.179 0.120 0.122 0.358 -> 0.243 0.183 0.266 0.157 0.159
    # 0.395 (5 of 6 worse), ORB+KLT the same except s30 0.055 -> 0.160. Not a win on every
    # run, so off (notes/helpers/vo_spreads.md).
    kf_thin_parallax_deg: float = 0.0
    kf_thin_critical_points: int = 25
    tri_min_angle_deg: float = 0.5      # triangulation: minimum ray angle
    tri_max_reproj_px: float = 2.0
    # A new keyframe's correspondence that fails triangulation against the last keyframe
    # (ray angle) is triangulated against the oldest of this many keyframes before it that
    # still observes its feature (links kept per keyframe; 0 = off). Measured with 3: s29
    # two-lap render SIFT+BF 2.155 -> 0.425 % of the path; kitti06 drop protocol all frames
    # 0.0223 -> 0.0203 m, drops 0.0301 -> 0.0296 m (paired log-ATE -0.022 +- 0.073, ratio
    # 1.35 -> 1.46x); s29 ORB+KLT 0.254 -> 0.171 %. All ten two-lap renders of
    # bench/vo_restart_bench.py (sixth session): SIFT+BF median 0.219 -> 0.173 %, worst 2.155 ->
    # 0.505 %; ORB+KLT median 0.254 -> 0.214 %, worst 0.602 -> 0.572 % (issue 9's bounds met with
    # 3, not with 0). Off because it biases the camera-height scale: kitti06 with camera_height,
    # starts 0-5, Sim(3) ATE 0.025-0.047 -> 0.017-0.024 m but SE(3) 0.06-0.42 -> 0.79-1.06 % of
    # the path (metric scale 1.473 -> 1.427 at start 0), and a map-scaled 40-frame run
    # (tests/mapping/test_geomap.py) 0.54 -> 1.34 m; notes/helpers/vo_spreads.md.
    tri_older_keyframes: int = 0
    # ---- bundle adjustment ------------------------------------------------------------------
    ba_window: int = 7                  # keyframes in the sliding window (0 = no BA)
    # Levenberg-Marquardt iterations per window (at most), stopping once a step lowers the cost
    # by less than ba_rel_tol of it. Measured on the kitti06 windows (ORB+KLT and SIFT+BF): the
    # third step gains 0.01-0.4 %, the fourth 0.01-0.1 %, so most windows stop after 3-4 steps
    # instead of 6, and the next window continues from there.
    ba_iterations: int = 6
    ba_rel_tol: float = 1e-3
    ba_every: int = 1                   # run the BA at every n-th keyframe
    # Solve the window in a background thread while the next frame's correspondences (KLT or
    # descriptor matching, which need the keyframe but not the map) are found; it is applied
    # before the map is used, so the result is identical to solving in line.
    ba_async: bool = True
    ba_huber_px: float = 1.5
    # Soft prior on the already-adjusted keyframes' translations in each window, standard
    # deviation this fraction of the window's keyframe spacing (0 = off; ``vo.ba``
    # ``with_translation_prior``): a stand-in for marginalising the keyframes that left it.
    # kitti06 drop protocol, paired log-ATE change against off: 0.5 -0.007+-0.015, 0.1
    # -0.030+-0.022 (seeds 0-9) and -0.056+-0.028 (seeds 10-19; 60 runs -0.043+-0.018, all
    # frames 0.0223 -> 0.0219 m, so the ratio stays 1.38x), 0.03 +0.018+-0.049 (ratio 1.57x).
    # s29's two-lap render (SIFT+BF) with 0.1: 2.155 -> 2.611 % of the path. Off until the
    # other nine renders and the test files are rerun with it.
    ba_prior_rel: float = 0.0
    # ---- absolute scale ---------------------------------------------------------------------
    # Camera height above the ground plane in metres (KITTI 1.65; the kart's 0.19, thesis).
    camera_height: float | None = None
    ground_max_tilt_deg: float = 25.0   # allowed angle between plane normal and camera y axis
    ground_min_points: int = 12
    # Single-keyframe plane fits scatter by ~10 % (kitti06); the map's scale drifts far more
    # slowly, so keyframe scales are averaged with a Gaussian of this many keyframes.
    ground_window: float = 50.0
    # Road tracks (vo.ground.track_ground) refined at full resolution in a window of this many
    # pixels after the 21 px pyramid track (0 = off): one LK translation over 21 px is biased on
    # a strongly foreshortened road. With the ground-truth poses (tracks alone), fitted / true
    # camera height, median over the frame pairs: kitti06 1.114 -> 1.017 (7 / 11 px: 1.030 /
    # 1.024; bootstrap sd 0.02-0.035), vo-kart30 1.0029 -> 1.0007. Camera-height SE(3) ATE % of
    # the path, kitti06 starts 0-5 with tri_older_keyframes=3: 0.79-1.06 -> 0.04-0.35 (7 / 9 /
    # 11 px alike); with 0: 0.06-0.42 -> 0.29-0.68 (7 px: 0.10-0.55, 11 px: 0.11-0.40), because
    # the default's figure was two biases cancelling (road tracks -9 % in scale, keyframe map
    # points +3 %); vo-kart30 SIFT+BF 0.191 -> 0.125 (older 3: 0.106 -> 0.097), ORB+KLT 0.302 ->
    # 0.193 (0.208 -> 0.091). Off while tri_older_keyframes is: notes/helpers/vo_ground_scale.md.
    ground_refine_window: int = 0
    max_lost: int = 3                   # frames lost in a row before the map is restarted
    # When PnP fails, the essential matrix to the keyframe gives the direction of the motion;
    # its length comes from the constant-velocity prediction (without timing in the timestamps a
    # dropped frame predicts a single step) or, if set, from the map points among its inliers
    # (their keyframe depths against a unit-baseline triangulation; needs no timing). Measured
    # on the kitti06 drop protocol (bench/vo_drop_bench.py, 30 runs): 7 runs change, 4 better
    # 3 worse, ratio to the all-frames median 1.35 -> 1.33 (spread 0.09): no gain shown, so off.
    recover_scale_from_map: bool = False
    # That recovered pose (and a rotation-only one) can be refined on the keyframe's map points
    # among the correspondences, too few for PnP, together with the epipolar terms of the
    # relative-pose inliers (``vo.pose.refine_pose_two_view``), if at least this many map points
    # agree (0 = off). Issue 9's s29 two-lap render (circuit ccw zigzag, 30 frames/s) has its
    # scale jumps at a bend facing a hedge, where the essential-matrix poses were 0.21-0.29 deg
    # off in rotation (0.01-0.06 elsewhere); over six clips through that bend the scale
    # after/before moved from mean |log| 0.32 to 0.27, but the whole two-lap run got worse
    # (2.155 -> 3.99 % of the path: its scale also drifts where every frame becomes a keyframe,
    # without any recovery), so off (notes/helpers/vo_spreads.md).
    recover_min_points: int = 0
    # The restarted map's scale: its first baseline is the distance covered at the speed before
    # the loss. Else the old map's median depth is given to the new scene (issue 9: a circuit
    # run's new map came back 3x off where a near hedge replaced a far view). Measured on 20-frame
    # gaps at five places of a rendered lap: scale after / before the restart 0.94-1.09 (with
    # the depth rule 0.95-1.51; tests/vo/test_vo_synthetic.py).
    restart_scale_from_motion: bool = True
    # ---- misc ---------------------------------------------------------------------------------
    max_frames: int | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, path: str | Path | None = None) -> None:
        """Types (``vo.settings.check_fields``) and ranges; a :class:`VOError` naming the
        setting (and ``path``) otherwise."""
        from vo.settings import check_fields

        check_fields(self, VOError, path)

        def bad(msg: str) -> None:
            raise VOError(msg, path)

        if self.features not in FEATURE_TYPES:
            bad(f"features must be one of {', '.join(FEATURE_TYPES)}, got {self.features!r}")
        if self.matcher not in MATCHER_TYPES:
            bad(f"matcher must be one of {', '.join(MATCHER_TYPES)}, got {self.matcher!r}")
        if self.essential_method not in ESSENTIAL_METHODS:
            bad(f"essential_method must be one of {', '.join(ESSENTIAL_METHODS)}, got "
                f"{self.essential_method!r}")
        if not 0.5 <= self.ratio <= 0.95:
            bad(f"ratio must be in [0.5, 0.95], got {self.ratio}")
        if not 0 < self.init_parallax_fading_deg <= self.init_parallax_deg:
            bad("init_parallax_fading_deg must be positive and at most init_parallax_deg")
        if self.n_features < 50:
            bad(f"n_features must be at least 50, got {self.n_features}")
        if self.grid_rows < 1 or self.grid_cols < 1:
            bad("grid_rows and grid_cols must be at least 1")
        if self.detect_scale is not None and not 0.2 <= self.detect_scale <= 2.0:
            bad(f"detect_scale must be in [0.2, 2], got {self.detect_scale}")
        if self.camera_height is not None and not self.camera_height > 0:
            bad(f"camera_height must be positive (metres), got {self.camera_height}")
        if self.max_frames is not None and self.max_frames < 1:
            bad(f"max_frames must be at least 1, got {self.max_frames}")
        if self.ba_window < 0 or self.ba_window == 1 or self.ba_window == 2:
            bad(f"ba_window must be 0 (off) or at least 3 keyframes, got {self.ba_window}")
        # OpenCV's window-based calls (LK, cornerSubPix-like refinement) need odd windows >= 3
        for name in ("klt_window", "refine_window"):
            v = getattr(self, name)
            if v < 3 or v % 2 == 0:
                bad(f"{name} must be an odd number of pixels >= 3, got {v}")
        if self.ground_refine_window and (self.ground_refine_window < 3
                                          or self.ground_refine_window % 2 == 0):
            bad("ground_refine_window must be 0 (off) or an odd number of pixels >= 3, got "
                f"{self.ground_refine_window}")
        if not 0 <= self.klt_levels <= 8:
            bad(f"klt_levels must be in 0..8 pyramid levels, got {self.klt_levels}")
        # ORB's pyramid (scale 1.2 per level) fails inside OpenCV from some 30-100 levels on
        # (cv2.error in resize at 100 on 848x240); 16 is twice OpenCV's default of 8
        if not 1 <= self.orb_levels <= 16:
            bad(f"orb_levels must be in 1..16, got {self.orb_levels}")
        if self.grid_rows > 64 or self.grid_cols > 64:
            bad(f"grid_rows and grid_cols must be at most 64, got {self.grid_rows}x"
                f"{self.grid_cols}")
        at_least = {"klt_max_iter": 1, "klt_features": 50, "klt_min_tracks": 0,
                    "orb_fast_threshold": 1, "min_inliers": 5,
                    "min_pnp_points": 4, "pnp_iterations": 1, "kf_min_points": 0,
                    "kf_max_gap": 1, "kf_critical_points": 0, "ba_iterations": 1, "ba_every": 1,
                    "ground_min_points": 3, "max_lost": 0,
                    "recover_min_points": 0, "local_map_keyframes": 0,
                    "kf_thin_critical_points": 0, "tri_older_keyframes": 0}
        for name, lo in at_least.items():
            if getattr(self, name) < lo:
                bad(f"{name} must be at least {lo}, got {getattr(self, name)}")
        if self.klt_min_tracks > self.klt_features:
            bad(f"klt_min_tracks ({self.klt_min_tracks}) must not exceed klt_features "
                f"({self.klt_features})")
        positive = ("essential_threshold_px", "pnp_threshold_px", "tri_max_reproj_px",
                    "ba_huber_px", "init_parallax_deg", "kf_parallax_deg", "ground_window")
        for name in positive:
            if not getattr(self, name) > 0:
                bad(f"{name} must be positive, got {getattr(self, name)}")
        non_negative = ("ba_prior_rel", "refine_fb_max_px", "klt_fb_max_px", "klt_epipolar_px",
                        "search_radius_px", "kf_min_parallax_deg", "tri_min_angle_deg",
                        "ba_rel_tol", "kf_thin_parallax_deg")
        for name in non_negative:
            if getattr(self, name) < 0:
                bad(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.essential_prob < 1:
            bad(f"essential_prob must be in (0, 1), got {self.essential_prob}")
        if not 0 < self.kf_min_tracked_ratio <= 1:
            bad(f"kf_min_tracked_ratio must be in (0, 1], got {self.kf_min_tracked_ratio}")
        if not 0 <= self.ground_max_tilt_deg < 90:
            bad(f"ground_max_tilt_deg must be in [0, 90), got {self.ground_max_tilt_deg}")

    def parallax_px(self, deg: float, focal: float) -> float:
        """An angle as pixels of flow for focal length ``focal``."""
        import math

        return float(focal * math.tan(math.radians(deg)))

    @property
    def binary(self) -> bool:
        return self.features == "orb"

    @property
    def fuse(self) -> bool:
        """Whether broken tracks are linked to their older map points (``fuse_points``)."""
        return self.camera_height is None if self.fuse_points is None else self.fuse_points

    def detect_scale_for(self, width: int) -> float:
        """Detection image scale for images ``width`` pixels wide."""
        if self.detect_scale is not None:
            return float(self.detect_scale)
        if self.features in ("sift", "rootsift"):
            return float(min(1.0, max(0.5, SIFT_DETECT_WIDTH / max(width, 1))))
        return 1.0

    def replace(self, **changes: Any) -> VOConfig:
        """A copy with ``changes`` applied; ``None`` values are ignored (unset CLI options)."""
        changes = {k: v for k, v in changes.items() if v is not None}
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise VOError(f"unknown VO setting(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, values: dict[str, Any], path: str | Path | None = None) -> VOConfig:
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise VOError(f"unknown VO setting(s): {', '.join(unknown)}", path)
        try:
            cfg = cls(**values)
        except VOError as e:
            raise VOError(e.message, path) from None
        except TypeError as e:
            raise VOError(f"bad VO settings: {e}", path) from None
        return cfg

    @classmethod
    def from_toml(cls, path: str | Path) -> VOConfig:
        """Settings from a TOML file: keys under ``[vo]`` (or at the top level), read as
        ``--config`` reads them (:mod:`vo.settings`; other sections are checked too)."""
        from vo.settings import Settings, file_layer

        return Settings([file_layer(path, "vo")]).build("vo")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

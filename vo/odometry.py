"""Monocular visual odometry: keyframes, a triangulated local map and 3D-2D tracking.

Per frame: correspondences to the current keyframe (descriptor matching, or KLT tracks seeded in
the keyframe), then the camera pose by PnP RANSAC against the keyframe's map points. A new
keyframe is made when too few map points are still seen or the parallax has grown; it
triangulates the correspondences that have no map point yet, so every new point lives in the
scale of the old ones and the trajectory is consistent up to one global scale. A sliding-window
bundle adjustment refines the last keyframes and their points; with a known camera height the
ground plane under the camera fixes the absolute scale.

Before the map exists (too little parallax from the first frame) frames get the rotation only;
frames that cannot be tracked (no features, no overlap) are filled with the constant-velocity
prediction and counted in the statistics.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterable

import numpy as np

from vo.camera import PinholeCamera
from vo.config import VOConfig
from vo.features import _to_gray
from vo.frontend import PreparedFrame, make_frontend
from vo.ground import metric_trajectory
from vo.keyframes import KeyframeLinks, KeyframeThresholds, keyframe_reasons
from vo.localmap import LocalBA, attach_points, window_ids
from vo.mapinit import first_points, resolve_pending, restart_baseline, start_pose
from vo.maptrack import search_by_projection, track_motion_model
from vo.motion import MotionModel
from vo.pose import inv_T, make_T, rotation_parallax, solve_pnp
from vo.recovery import recover
from vo.roadscale import RoadTracks
from vo.threads import one_blas_thread, opencv_threads, prefetch
from vo.trajectory import Trajectory
from vo.vomap import FrameRecord, Keyframe, MapPoints, MapSnapshot, Observation, snapshot
from vo.vostats import VOResult, VOStats

__all__ = ["MonocularVO", "PreparedFrame", "VOResult", "VOStats", "run_vo"]

log = logging.getLogger(__name__)


class MonocularVO:
    """Feed frames with :meth:`process`; read the result with :meth:`trajectory`.

    The orchestrator: correspondences come from the front end (:mod:`vo.frontend`), the map
    starts in :mod:`vo.mapinit`, keyframe points and the bundle adjustment are in
    :mod:`vo.localmap`, the motion model in :mod:`vo.motion`, tracking by projection in
    :mod:`vo.maptrack`, recovery in :mod:`vo.recovery`, the keyframe decision and links in
    :mod:`vo.keyframes`, the camera-height road tracks in :mod:`vo.roadscale`. Here: the PnP
    against the keyframe, what the start-up and the recovery decide applied to the VO's state,
    filled frames and map restarts, and making keyframes.
    """

    def __init__(self, camera: PinholeCamera, config: VOConfig | None = None) -> None:
        self.cfg = cfg = config or VOConfig()
        self.camera = camera
        self.K = camera.K
        self.frontend = make_frontend(camera, cfg)
        self.klt_mode = self.frontend.klt_mode
        self.matcher = self.frontend.matcher
        self.map = MapPoints()
        self.kfs: dict[int, Keyframe] = {}
        self.kf: Keyframe | None = None
        self.initialised = False
        self.records: list[FrameRecord] = []
        self.stats = VOStats()
        self.motion = MotionModel()  # the last tracked frames' poses
        self._ts = float("nan")      # timestamp of the frame being processed
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # before the map exists
        self._init_depth = 10.0      # median depth (map units) given to a new map
        self._lost = 0               # consecutive frames filled by prediction
        # (speed, in time?) before the last map restart, until the new map has its scale
        self._restart_speed: tuple[float, bool] | None = None
        self._map_start = 0          # first keyframe id of the current map (after a restart)
        self.links = KeyframeLinks(cfg.tri_older_keyframes)
        f = 0.5 * (camera.fx + camera.fy)
        self._init_par_px = cfg.parallax_px(cfg.init_parallax_deg, f)
        self._init_fading_px = cfg.parallax_px(cfg.init_parallax_fading_deg, f)
        self._kf_thr = KeyframeThresholds.from_config(cfg, f)
        self._kf_hooks: list[Callable[[MonocularVO, Keyframe], None]] = []
        self.ba = LocalBA(cfg, self.K)
        # camera height: road corners, frame to frame
        self.road = RoadTracks(camera, cfg.ground_refine_window)
        if cfg.ba_window:
            self._kf_hooks.append(_local_ba)

    # ---- public ---------------------------------------------------------------------------
    def process(self, image: np.ndarray, timestamp: float,
                prepared: PreparedFrame | None = None) -> FrameRecord:
        """Track one frame (grey or BGR image); returns its record (pose, status, counts).

        ``prepared``: :meth:`prepare` of this image, if it was computed ahead.
        """
        t0 = time.perf_counter()
        with one_blas_thread():
            pre = self.prepare(image) if prepared is None else prepared
            rec = self._process(image, float(timestamp), pre)
            if self.cfg.camera_height is not None:
                grey = pre.grey if pre.grey is not None else _to_gray(image)
                self.road.add(grey, rec.status, len(self.records) - 1)
        self.records.append(rec)
        st = self.stats
        st.frames += 1
        st.inliers.append(rec.inliers)
        st.matches_before.append(rec.matches_before)
        st.matches_after.append(rec.matches_after)
        st.status.append(rec.status)
        if rec.status == "filled":
            st.failed.append(len(self.records) - 1)
        else:
            self._lost = 0
        st.seconds += time.perf_counter() - t0
        return rec

    def trajectory(self) -> Trajectory:
        """Camera-to-world poses, one per processed frame (keyframe poses as last refined)."""
        self.finish_ba()
        poses = np.empty((len(self.records), 4, 4))
        for i, r in enumerate(self.records):
            poses[i] = inv_T(r.T_rel @ self.kfs[r.kf_id].T_cw)
        traj = Trajectory(np.array([r.timestamp for r in self.records]), poses)
        if self.cfg.camera_height is not None and len(traj):
            traj = metric_trajectory(traj, list(self.kfs.values()), self.map, self.camera,
                                     self.cfg, self.stats, self.road.pairs)
        return traj

    def snapshot(self) -> MapSnapshot:
        """The keyframes, map points and per-frame attachments as frozen data (for retrieval
        and mapping); call after :meth:`trajectory` so the metric scale, if any, is known."""
        self.finish_ba()
        scale = self.stats.metric_scale if self.cfg.camera_height is not None else 1.0
        return snapshot(self.kfs, self.map, self.records, self.camera.undistorted(), scale)

    def finish_ba(self) -> None:
        """Wait for the background bundle adjustment, if one runs, and apply its result."""
        self.ba.finish(self.map)

    def close(self) -> None:
        """Finish background work and release its thread (``process`` may still be called)."""
        self.ba.close(self.map)

    def window_ids(self, n: int) -> list[int]:
        """Ids of the last ``n`` keyframes of the current map (oldest first)."""
        return window_ids(self.kfs, self._map_start, n)

    def prepare(self, image: np.ndarray) -> PreparedFrame:
        """The per-frame work that depends on the image only (grey image, features): safe to
        run ahead of :meth:`process` in another thread (see :func:`run_vo`)."""
        return self.frontend.prepare(image)

    # ---- main step --------------------------------------------------------------------------
    def _process(self, image: np.ndarray, ts: float, pre: PreparedFrame) -> FrameRecord:
        cfg = self.cfg
        self._ts = ts
        # the correspondences need only the keyframe, not the map: they overlap the bundle
        # adjustment still running from the last keyframe, which is applied before the map is
        # used, so results are exactly those of running the BA in line
        ob = self.frontend.observe(pre, self.kf)
        self.finish_ba()
        frame = len(self.records)
        nb, na = ob.n_before, ob.n_after
        if self.kf is None or (not self.initialised and len(self.kf.xy) == 0):
            kf = self._new_keyframe(frame, self._predict(frame), ob, image, None, None)
            if kf is None:
                return self._filled(ts, nb, na)
            return FrameRecord(kf.id, np.eye(4), ts, "keyframe", 0, nb, na)
        kf = self.kf
        if len(ob.kf_i) < max(cfg.min_inliers, 8):
            return self._filled(ts, nb, na, ob, image)
        if not self.initialised:
            return self._initialise(frame, ts, ob, image)
        pids = kf.pids[ob.kf_i]
        has = self.map.valid(pids)
        pnp = solve_pnp(self.map.xyz[pids[has]], ob.p_cur[has], self.K,
                        threshold=cfg.pnp_threshold_px, iterations=cfg.pnp_iterations,
                        min_inliers=cfg.min_pnp_points)
        if pnp.ok:
            T = pnp.T_cw
            mapped_ok = np.flatnonzero(has)[pnp.inliers]   # correspondences with a map point
            good = ~has
            n_seen = len(mapped_ok)
        else:
            # too few of the keyframe's map points: the window's points, found by projection
            # from the constant-velocity prediction (descriptor modes)
            found = None
            if self.matcher is not None and self.motion.has_velocity:
                found = track_motion_model(self._predict(frame), ob, self.map,
                                           self._search_window(), self.K, self.camera.size,
                                           cfg)
            if found is None:
                return self._recover(frame, ts, ob, image)
            T, n_seen = found
            log.debug("frame %d: tracked by the motion model (%d map points)", frame, n_seen)
            good = ~has
            good[np.isin(ob.cur_idx, ob.extra_cur)] = False    # those now have a map point
        self.frontend.filter_unmapped(good, T, kf, ob, self.K)
        if pnp.ok:
            good[mapped_ok] = True                          # PnP inliers + not-yet-mapped
        sel = np.flatnonzero(good)
        if pnp.ok and self.matcher is not None and cfg.search_radius_px > 0:
            T, n_seen = search_by_projection(T, ob, pids[mapped_ok], mapped_ok, self.map, kf,
                                             self._search_window(), self.K, self.camera.size,
                                             cfg)
        self._remember(frame, T)
        R_rel = T[:3, :3] @ kf.T_cw[:3, :3].T
        par = float(np.median(rotation_parallax(kf.xy[ob.kf_i], ob.p_cur, R_rel, self.K)))
        why = keyframe_reasons(par, n_seen, len(sel), frame - kf.frame, kf.n_points,
                               self._kf_thr, cfg, self.frontend.too_few_tracks)
        self.stats.kf_reasons.append(why)
        if any(why):
            new = self._new_keyframe(frame, T, ob, image, sel, kf)
            if new is not None:
                return FrameRecord(new.id, np.eye(4), ts, "keyframe", n_seen, nb, na)
        self.frontend.keep(ob, sel)
        return FrameRecord(kf.id, T @ inv_T(kf.T_cw), ts, "tracked", n_seen, nb, na)

    def _initialise(self, frame: int, ts: float, ob: Observation,
                    image: np.ndarray) -> FrameRecord:
        """One frame before the map exists: start the map from it if the two views allow
        (:mod:`vo.mapinit`), else keep its rotation and let it wait for the map."""
        cfg, kf = self.cfg, self.kf
        nb, na = ob.n_before, ob.n_after
        p_kf = kf.xy[ob.kf_i]
        n_corr = len(ob.kf_i)
        fading = (n_corr < 3 * cfg.min_inliers or self.frontend.first_keyframe_fading(n_corr))
        rel = start_pose(p_kf, ob.p_cur, fading, self.K, cfg, self._init_par_px,
                         self._init_fading_px)
        if rel.kind == "failed":
            return self._filled(ts, nb, na, ob, image)
        if rel.kind == "ok":
            base = restart_baseline(self._restart_speed, self._frame_time(frame),
                                    self._frame_time(kf.frame), frame, kf.frame)
            first = first_points(rel, p_kf, ob.p_cur, kf.T_cw, self.K, cfg, self._init_depth,
                                 base)
            if first is not None:
                self._restart_speed = None
                sel = first.sel
                ids = self.map.add(first.Xw, None if kf.desc is None else kf.desc[ob.kf_i[sel]])
                kf.pids[ob.kf_i[sel]] = ids
                self.initialised = True
                last = self.motion.last_frame
                if last is None or last < kf.frame:
                    self._remember(kf.frame, kf.T_cw)     # a velocity for the prediction
                self._remember(frame, first.T)
                new = self._new_keyframe(frame, first.T, ob, image, np.flatnonzero(rel.inliers),
                                         kf)
                if new is not None:
                    resolve_pending(self._pending, self.records, self.kfs, self.map, self.K,
                                    cfg)
                    return FrameRecord(new.id, np.eye(4), ts, "keyframe", len(sel), nb, na)
        # rotation only (or not yet enough parallax): keep the rotation, invent no translation
        T = make_T(rel.R, np.zeros(3)) @ kf.T_cw
        self._remember(frame, T)
        status = "rotation" if rel.kind == "rotation" else "init"
        if fading:
            # the first keyframe is leaving the view: start again from this frame
            self._pending.clear()
            new = self._new_keyframe(frame, T, ob, image, np.flatnonzero(rel.inliers), None)
            if new is not None:
                return FrameRecord(new.id, np.eye(4), ts, status, rel.n_inliers, nb, na)
        self._pending.append((frame, ob.kf_i.copy(), ob.p_cur.copy()))
        self.frontend.keep(ob)
        return FrameRecord(kf.id, T @ inv_T(kf.T_cw), ts, status, rel.n_inliers, nb, na)

    def _recover(self, frame: int, ts: float, ob: Observation, image: np.ndarray) -> FrameRecord:
        """PnP failed: the pose from :func:`vo.recovery.recover`; the keyframe kept (rotation)
        or the frame made a keyframe; filled if nothing was recovered."""
        kf = self.kf
        got = recover(ob, kf, self._predict(frame), self.map, self.K, self.cfg, frame)
        if got is None:
            return self._filled(ts, ob.n_before, ob.n_after, ob, image)
        self._remember(frame, got.T)
        if got.keep_keyframe:
            self.frontend.keep(ob)
            return FrameRecord(kf.id, got.T @ inv_T(kf.T_cw), ts, "rotation", got.n_inliers,
                               ob.n_before, ob.n_after)
        new = self._new_keyframe(frame, got.T, ob, image, np.flatnonzero(got.inliers), kf)
        if new is None:
            return self._filled(ts, ob.n_before, ob.n_after)
        log.debug("frame %d: PnP failed, recovered from the essential matrix (%s)", frame,
                  got.kind)
        return FrameRecord(new.id, np.eye(4), ts, "keyframe", got.n_inliers, ob.n_before,
                           ob.n_after)

    # ---- pieces ---------------------------------------------------------------------------
    def _filled(self, ts: float, n_before: int, n_after: int, ob: Observation | None = None,
                image: np.ndarray | None = None) -> FrameRecord:
        """A frame that could not be tracked: the constant-velocity prediction, counted.

        After ``max_lost`` such frames in a row the map is abandoned and started again from
        this frame (at the predicted pose, with the old map's depth as its scale).
        """
        T = self._predict(len(self.records))
        self._lost += 1
        if ob is not None and self._lost >= self.cfg.max_lost and self.kf is not None:
            if self.initialised:
                self._init_depth = self._median_depth(self.kf)
                if self.cfg.restart_scale_from_motion:
                    self._restart_speed = self.motion.speed()
            self.initialised = False
            self._pending.clear()
            kf = self._new_keyframe(len(self.records), T, ob, image, None, None)
            if kf is not None:
                log.info("frame %d: tracking lost, map restarted", len(self.records))
                self._lost = 0
                return FrameRecord(kf.id, np.eye(4), ts, "filled", 0, n_before, n_after)
        if self.kf is None:
            # nothing to refer to yet: a placeholder keyframe without features
            kf = Keyframe(len(self.kfs), len(self.records), T, np.zeros((0, 2)),
                          np.zeros((0, 2)), None, np.zeros(0, dtype=np.int64))
            self.kfs[kf.id] = kf
            self.kf = kf
            return FrameRecord(kf.id, np.eye(4), ts, "filled", 0, n_before, n_after)
        return FrameRecord(self.kf.id, T @ inv_T(self.kf.T_cw), ts, "filled", 0,
                           n_before, n_after)

    def _median_depth(self, kf: Keyframe) -> float:
        ok = self.map.valid(kf.pids)
        if not ok.any():
            return self._init_depth
        X = self.map.xyz[kf.pids[ok]]
        z = (X @ kf.T_cw[:3, :3].T + kf.T_cw[:3, 3])[:, 2]
        return float(np.median(z[z > 0])) if (z > 0).any() else self._init_depth

    def _search_window(self) -> list[Keyframe]:
        """The keyframes whose points tracking by projection searches."""
        cfg = self.cfg
        return [self.kfs[i] for i in self.window_ids(max(cfg.ba_window, 3,
                                                          cfg.local_map_keyframes))]

    def _predict(self, frame: int) -> np.ndarray:
        """The motion model's pose of ``frame`` (see :meth:`vo.motion.MotionModel.predict`)."""
        return self.motion.predict(frame, self._frame_time(frame), self.initialised,
                                   None if self.kf is None else self.kf.T_cw)

    def _frame_time(self, frame: int) -> float:
        """Timestamp of a processed frame, or of the one being processed (else NaN)."""
        if frame < len(self.records):
            return self.records[frame].timestamp
        return self._ts if frame == len(self.records) else float("nan")

    def _remember(self, frame: int, T: np.ndarray) -> None:
        self.motion.remember(frame, self._frame_time(frame), T)

    def _new_keyframe(self, frame: int, T: np.ndarray, ob: Observation, image: np.ndarray,
                      sel: np.ndarray | None, prev: Keyframe | None) -> Keyframe | None:
        """Make the current frame a keyframe; attach or triangulate the map points of its
        correspondences to ``prev`` (:func:`vo.localmap.attach_points`).

        ``sel`` picks the correspondences (to ``prev``) that are kept.
        """
        cfg = self.cfg
        sel = np.zeros(0, dtype=np.int64) if sel is None else np.asarray(sel, dtype=np.int64)
        f = self.frontend.keyframe_features(ob, sel, image)
        xy, desc, cur_idx = f.xy, f.desc, f.cur_idx
        if len(xy) < max(cfg.min_inliers, 8):
            return None
        pids = np.full(len(xy), -1, dtype=np.int64)
        if len(ob.extra_cur):
            pids[ob.extra_cur] = ob.extra_pid
        if prev is not None and len(sel):
            attach_points(self.map, prev, T, pids, cur_idx, ob.kf_i[sel], ob.p_cur[sel], desc,
                          self.K, cfg, self.stats, self.initialised,
                          self.links.older(self.kfs, self._map_start, prev, ob.kf_i[sel]))
        if desc is not None and self.map.desc is not None:
            m = pids >= 0
            self.map.desc[pids[m]] = desc[m]             # latest appearance of each point
        kf = Keyframe(len(self.kfs), frame, T.copy(), xy, f.raw, desc, pids)
        self.links.add(kf.id, len(xy), cur_idx,
                       ob.kf_i[sel] if prev is not None and len(sel) else None)
        if prev is None:
            self._map_start = kf.id     # a new map: older keyframes share no points with it
        self.kfs[kf.id] = kf
        self.kf = kf
        self.stats.keyframes += 1
        self.frontend.on_keyframe(kf, ob)
        if self.initialised:
            for hook in self._kf_hooks:
                hook(self, kf)
        self.frontend.finish_keyframe(kf, image, f)
        return kf


def _local_ba(vo: MonocularVO, kf: Keyframe) -> None:
    """Keyframe hook: the sliding-window bundle adjustment over the last ``ba_window``
    keyframes (every ``ba_every``-th keyframe; see :class:`vo.localmap.LocalBA`)."""
    if vo.cfg.ba_every > 1 and kf.id % vo.cfg.ba_every:
        return
    vo.finish_ba()
    vo.ba.run([vo.kfs[i] for i in vo.window_ids(vo.cfg.ba_window)], vo.map)


def run_vo(frames: Iterable, camera: PinholeCamera, config: VOConfig | None = None,
           progress: Callable[[Iterable], Iterable] | None = None,
           read_ahead: bool = True) -> VOResult:
    """Run :class:`MonocularVO` over ``frames`` (``vo.sources.Frame`` or (timestamp, image)).

    With ``read_ahead`` the next frames are read and their features extracted in background
    threads while this one is tracked (same results, less wall time: the measured speed-up is
    in ``bench/vo_bench.py``).
    """
    vo = MonocularVO(camera, config)
    it = progress(frames) if progress is not None else frames
    limit = vo.cfg.max_frames

    def unpack(fr) -> tuple[float, np.ndarray]:
        return fr if isinstance(fr, tuple) else (fr.timestamp, fr.image)

    def work(fr) -> PreparedFrame:
        with one_blas_thread():
            return vo.prepare(unpack(fr)[1])

    # Descriptor modes extract features of the next two frames at once, each in one OpenCV
    # thread: SIFT's own parallel loops gain little (one frame: 69 vs 72 ms on 2 vs 1 threads),
    # two frames side by side more than double the extraction throughput (72 -> 33 ms/frame);
    # the whole SIFT+BF run on kitti06: 63 -> 59 ms/frame. KLT's per-frame work is only the
    # grey image, and LK keeps OpenCV's threads.
    parallel = read_ahead and not vo.klt_mode
    stream = (prefetch(it, work, depth=3 if parallel else 1, workers=2 if parallel else 1)
              if read_ahead else ((fr, None) for fr in it))
    t0 = time.perf_counter()
    # one BLAS thread for the whole run: the threads' own limits then nest without undoing
    # each other (threadpoolctl limits are process-wide)
    with one_blas_thread(), (opencv_threads(1) if parallel else contextlib.nullcontext()):
        try:
            for k, (fr, pre) in enumerate(stream):
                if limit is not None and k >= limit:
                    break
                ts, img = unpack(fr)
                vo.process(img, ts, pre)
            vo.close()
        finally:
            close = getattr(stream, "close", None)
            if close is not None:
                close()
    # wall time of the whole run: the read-ahead's work is included, whichever thread did it
    vo.stats.seconds = time.perf_counter() - t0
    traj = vo.trajectory()
    return VOResult(traj, vo.stats, vo.snapshot())

"""The VO's front end: this frame's correspondences to the current keyframe.

Two implementations behind one interface, so the tracker never asks which one it has:

* :class:`DescriptorFrontend` -- features extracted in every frame and matched to the
  keyframe's descriptors (optionally refined to sub-pixel by aligning keyframe patches);
* :class:`KLTFrontend` -- corners detected in the keyframe and followed by Lucas-Kanade from
  frame to frame (no descriptors; the tracks kept are the front end's state).

Both give an :class:`vo.vomap.Observation` and the keyframe's features when a frame becomes a
keyframe.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from vo.camera import PinholeCamera
from vo.config import VOConfig
from vo.features import FeatureExtractor, Features
from vo.matching import DescriptorMatcher
from vo.pose import epipolar_errors_px, inv_T
from vo.tracking import KLTTracker, occupancy_mask
from vo.vomap import Keyframe, Observation

__all__ = ["DescriptorFrontend", "Frontend", "KLTFrontend", "KeyframeFeatures", "PreparedFrame",
           "make_frontend"]


@dataclass(frozen=True)
class PreparedFrame:
    """What :meth:`Frontend.prepare` computes from an image alone."""

    feats: Features | None       # descriptor modes: spread features (raw pixels)
    feats_u: np.ndarray | None   # ... undistorted
    grey: np.ndarray | None      # grey image for LK (tracking, or sub-pixel match refinement)


@dataclass(frozen=True)
class KeyframeFeatures:
    """The features a new keyframe gets (before any map point is attached)."""

    raw: np.ndarray              # N×2 raw pixels
    xy: np.ndarray               # N×2 undistorted pixels
    desc: np.ndarray | None      # N×D descriptors (None for KLT)
    cur_idx: np.ndarray          # index in the new keyframe of each kept correspondence
    deferred: bool               # KLT: new corners are detected after the BA is started
    keep_raw: np.ndarray         # KLT: raw pixels of the kept tracks


class Frontend:
    """Common part: the configuration and the per-thread feature extractors."""

    klt_mode = False
    matcher: DescriptorMatcher | None = None

    def __init__(self, camera: PinholeCamera, cfg: VOConfig) -> None:
        self.cfg = cfg
        self.camera = camera
        self.extractor = self._new_extractor()
        self._local = threading.local()
        self.klt = KLTTracker(cfg.klt_window, cfg.klt_levels, cfg.klt_fb_max_px,
                              max_iter=cfg.klt_max_iter)
        self._kf_pyr = None      # the keyframe's image pyramid

    def _extractor_here(self) -> FeatureExtractor:
        """This thread's feature extractor (OpenCV detector objects are not shared between
        threads; all are configured alike, so the features are the same)."""
        ex = getattr(self._local, "extractor", None)
        if ex is None:
            ex = self._local.extractor = (self.extractor if threading.current_thread()
                                          is threading.main_thread() else self._new_extractor())
        return ex

    def _new_extractor(self) -> FeatureExtractor:
        cfg = self.cfg
        return FeatureExtractor(cfg.features, cfg.n_features, (cfg.grid_rows, cfg.grid_cols),
                                cfg.detect_scale_for(self.camera.width), cfg.orb_fast_threshold,
                                cfg.orb_levels)

    # ---- interface (overridden) -----------------------------------------------------------
    def prepare(self, image: np.ndarray) -> PreparedFrame:
        """The per-frame work that depends on the image only: safe to run ahead in another
        thread."""
        raise NotImplementedError

    def observe(self, pre: PreparedFrame, kf: Keyframe | None) -> Observation:
        """This frame's correspondences to the keyframe ``kf``."""
        raise NotImplementedError

    def keep(self, ob: Observation, sel: np.ndarray | None = None) -> None:
        """The frame stays attached to the keyframe: follow the correspondences ``sel`` (all
        with ``None``) into the next frame."""

    def filter_unmapped(self, good: np.ndarray, T: np.ndarray, kf: Keyframe, ob: Observation,
                        K: np.ndarray) -> None:
        """Drop (in ``good``) unmapped correspondences the pose ``T`` contradicts."""

    def too_few_tracks(self, n_trk: int, enough_parallax: bool) -> bool:
        """Whether the front end needs a new keyframe to keep enough correspondences."""
        return False

    def first_keyframe_fading(self, n_corr: int) -> bool:
        """Whether the first keyframe is leaving the view (front-end specific part)."""
        return False

    def keyframe_features(self, ob: Observation, sel: np.ndarray,
                          image: np.ndarray) -> KeyframeFeatures:
        """The new keyframe's features, keeping the correspondences ``sel`` to the old one."""
        raise NotImplementedError

    def on_keyframe(self, kf: Keyframe, ob: Observation) -> None:
        """``kf`` was made from the frame of ``ob``: it is the reference from now on."""
        self._kf_pyr = ob.pyr

    def finish_keyframe(self, kf: Keyframe, image: np.ndarray, f: KeyframeFeatures) -> None:
        """Work left for after the keyframe's bundle adjustment started."""


class DescriptorFrontend(Frontend):
    """Descriptor matching to the keyframe (``matcher`` "bf" or "flann")."""

    def __init__(self, camera: PinholeCamera, cfg: VOConfig) -> None:
        super().__init__(camera, cfg)
        self.matcher = DescriptorMatcher(cfg.matcher, binary=cfg.binary, ratio=cfg.ratio,
                                         mutual=cfg.mutual)
        self.refiner = (KLTTracker(cfg.refine_window, 1, cfg.refine_fb_max_px)
                        if cfg.refine_matches else None)

    def prepare(self, image: np.ndarray) -> PreparedFrame:
        feats = self._extractor_here().extract(image)
        pyr = self.refiner.prepare(image) if self.refiner is not None else None
        return PreparedFrame(feats, self.camera.undistort_points(feats.xy), pyr)

    def observe(self, pre: PreparedFrame, kf: Keyframe | None) -> Observation:
        feats, feats_u, pyr = pre.feats, pre.feats_u, pre.grey
        if kf is None or len(feats) == 0 or kf.desc is None:
            return Observation.nothing(feats, feats_u, pyr)
        m = self.matcher.match(feats.descriptors, kf.desc)
        q, t = m.query_idx, m.train_idx
        raw = feats.xy[q]
        if pyr is not None and self._kf_pyr is not None and len(q):
            # sub-pixel refinement: align each keyframe patch in this (full-size) image,
            # starting at the matched keypoint, so the correspondence is patch-exact
            tr = self.refiner.track(self._kf_pyr, pyr, kf.raw_xy[t], init=raw)
            ok = tr.ok & (np.linalg.norm(tr.xy - raw, axis=1) < 2.5)
            raw = np.where(ok[:, None], tr.xy, raw)
            feats_u = feats_u.copy()
            feats_u[q] = self.camera.undistort_points(raw)
            feats = Features(feats.xy.copy(), feats.descriptors, feats.response)
            feats.xy[q] = raw
        return Observation(feats, feats_u, q, t, feats_u[q], raw, m.n_candidates,
                           m.n_after_ratio, pyr, float(m.distance.max()) if len(m) else np.inf)

    def keyframe_features(self, ob: Observation, sel: np.ndarray,
                          image: np.ndarray) -> KeyframeFeatures:
        return KeyframeFeatures(ob.feats.xy, ob.feats_u, ob.feats.descriptors, ob.cur_idx[sel],
                                False, np.zeros((0, 2)))


class KLTFrontend(Frontend):
    """KLT tracks seeded in the keyframe (``matcher`` "klt")."""

    klt_mode = True

    def __init__(self, camera: PinholeCamera, cfg: VOConfig) -> None:
        super().__init__(camera, cfg)
        # pyramid of the last tracked image, track positions (raw px), keyframe feature index
        self._pyr = None
        self._trk_raw = np.zeros((0, 2))
        self._trk_kf = np.zeros(0, dtype=np.int64)

    def prepare(self, image: np.ndarray) -> PreparedFrame:
        return PreparedFrame(None, None, self.klt.prepare(image))

    def observe(self, pre: PreparedFrame, kf: Keyframe | None) -> Observation:
        pyr = pre.grey
        if kf is None or self._pyr is None or len(self._trk_raw) == 0:
            return Observation.nothing(pyr=pyr)
        tr = self.klt.track(self._pyr, pyr, self._trk_raw)
        raw = tr.xy[tr.ok]
        return Observation(None, None, np.arange(len(raw)), self._trk_kf[tr.ok],
                           self.camera.undistort_points(raw), raw, len(self._trk_raw),
                           int(tr.ok.sum()), pyr)

    def keep(self, ob: Observation, sel: np.ndarray | None = None) -> None:
        if sel is None:
            # keep every track (a translating camera breaks the rotation-only model)
            self._pyr, self._trk_raw, self._trk_kf = ob.pyr, ob.raw_cur, ob.kf_i
        else:
            self._pyr, self._trk_raw, self._trk_kf = ob.pyr, ob.raw_cur[sel], ob.kf_i[sel]

    def filter_unmapped(self, good: np.ndarray, T: np.ndarray, kf: Keyframe, ob: Observation,
                        K: np.ndarray) -> None:
        # tracks without a map point: keep those consistent with the PnP pose's epipolar
        # geometry to the keyframe (the mapped ones are checked by PnP itself)
        if self.cfg.klt_epipolar_px > 0 and good.any():
            u = np.flatnonzero(good)
            err = epipolar_errors_px(T @ inv_T(kf.T_cw), kf.xy[ob.kf_i[u]], ob.p_cur[u], K)
            good[u[err > self.cfg.klt_epipolar_px]] = False

    def too_few_tracks(self, n_trk: int, enough_parallax: bool) -> bool:
        cfg = self.cfg
        return n_trk < (cfg.klt_min_tracks if enough_parallax else cfg.klt_min_tracks // 2)

    def first_keyframe_fading(self, n_corr: int) -> bool:
        return n_corr < self.cfg.klt_min_tracks

    def keyframe_features(self, ob: Observation, sel: np.ndarray,
                          image: np.ndarray) -> KeyframeFeatures:
        keep_raw, keep_u = ob.raw_cur[sel], ob.p_cur[sel]
        # new corners have no map point, so the BA does not need them: they are detected
        # once it runs (unless the kept tracks alone are too few for a keyframe)
        deferred = len(keep_raw) >= max(self.cfg.min_inliers, 8)
        f_raw = np.zeros((0, 2)) if deferred else self._new_corners(image, keep_raw)
        raw = np.vstack((keep_raw, f_raw))
        xy = np.vstack((keep_u, self.camera.undistort_points(f_raw)))
        return KeyframeFeatures(raw, xy, None, np.arange(len(sel)), deferred, keep_raw)

    def on_keyframe(self, kf: Keyframe, ob: Observation) -> None:
        super().on_keyframe(kf, ob)
        self._pyr = ob.pyr
        self._trk_raw, self._trk_kf = kf.raw_xy.copy(), np.arange(len(kf.raw_xy))

    def finish_keyframe(self, kf: Keyframe, image: np.ndarray, f: KeyframeFeatures) -> None:
        if not f.deferred:
            return
        f_raw = self._new_corners(image, f.keep_raw)
        kf.raw_xy = np.vstack((kf.raw_xy, f_raw))
        kf.xy = np.vstack((kf.xy, self.camera.undistort_points(f_raw)))
        kf.pids = np.concatenate((kf.pids, np.full(len(f_raw), -1, dtype=np.int64)))
        self._trk_raw, self._trk_kf = kf.raw_xy.copy(), np.arange(len(kf.raw_xy))

    def _new_corners(self, image: np.ndarray, keep_raw: np.ndarray) -> np.ndarray:
        """KLT seeds (raw pixels) away from the tracks kept, up to ``klt_features`` in all."""
        want = self.cfg.klt_features - len(keep_raw)
        if want <= 0:
            return np.zeros((0, 2))
        mask = occupancy_mask(image.shape, keep_raw, radius=max(4, self.klt.win[0] // 2))
        return self.extractor.detect(image, mask, n=want).xy


def make_frontend(camera: PinholeCamera, cfg: VOConfig) -> Frontend:
    """The front end ``cfg.matcher`` names."""
    return KLTFrontend(camera, cfg) if cfg.matcher == "klt" else DescriptorFrontend(camera, cfg)

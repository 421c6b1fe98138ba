"""When the VO makes a keyframe, and the feature links between consecutive keyframes.

:func:`keyframe_reasons` is the decision: too few map points still seen (relative to the
keyframe's, absolute, or critically few), the parallax grown past ``kf_parallax_deg``, too long
a gap, or too few front-end tracks; the point-count and gap rules wait for the parallax that
triangulates new points. :class:`KeyframeLinks` keeps, per keyframe, where each feature was
matched in the keyframe before, so a correspondence can be triangulated against an older
keyframe (``tri_older_keyframes``, :func:`vo.localmap.attach_points`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vo.config import VOConfig
from vo.vomap import Keyframe

__all__ = ["KeyframeLinks", "KeyframeThresholds", "keyframe_reasons"]


@dataclass(frozen=True)
class KeyframeThresholds:
    """The keyframe rules' parallax angles as median pixels of flow (rotation removed)."""

    par_px: float        # kf_parallax_deg: a keyframe at this parallax anyway
    min_par_px: float    # kf_min_parallax_deg: the point-count / gap rules wait for it
    thin_par_px: float   # kf_thin_parallax_deg: the same with a thin map (0: off)

    @classmethod
    def from_config(cls, cfg: VOConfig, focal: float) -> KeyframeThresholds:
        return cls(cfg.parallax_px(cfg.kf_parallax_deg, focal),
                   cfg.parallax_px(cfg.kf_min_parallax_deg, focal),
                   cfg.parallax_px(cfg.kf_thin_parallax_deg, focal))


def keyframe_reasons(par: float, n_seen: int, n_tracks: int, gap: int, kf_points: int,
                     thr: KeyframeThresholds, cfg: VOConfig,
                     too_few_tracks: Callable[[int, bool], bool]) -> list[bool]:
    """Which keyframe rules fire (a keyframe if any): ``par`` the median parallax (px) to the
    keyframe, ``n_seen`` its map points tracked, ``n_tracks`` the correspondences kept,
    ``gap`` frames since the keyframe, ``kf_points`` its map points when made;
    ``too_few_tracks(n_tracks, enough_parallax)`` is the front end's rule.

    Order: tracked ratio, min points, parallax, gap, front-end tracks, critical points.
    """
    # point-count / gap rules wait for enough parallax to triangulate new points
    enough = par >= thr.min_par_px
    critical = n_seen < cfg.kf_critical_points
    if thr.thin_par_px > 0 and n_seen < cfg.kf_min_points:
        # thin map: the point-count rules wait for the parallax that triangulates
        # (kf_thin_parallax_deg), unless PnP is about to fail
        enough = par >= thr.thin_par_px
        critical = n_seen < cfg.kf_thin_critical_points or (critical and enough)
    return [enough and n_seen < cfg.kf_min_tracked_ratio * max(kf_points, 1),
            enough and n_seen < cfg.kf_min_points, par > thr.par_px,
            enough and gap >= cfg.kf_max_gap,
            too_few_tracks(n_tracks, enough),
            critical]


class KeyframeLinks:
    """Per keyframe id: the index of each feature's match in the keyframe before (-1: none),
    for the last ``n_older + 2`` keyframes (nothing is kept with ``n_older`` 0)."""

    def __init__(self, n_older: int) -> None:
        self.n_older = n_older
        self._links: dict[int, np.ndarray] = {}

    def add(self, kf_id: int, n_features: int, cur_idx: np.ndarray,
            prev_idx: np.ndarray | None) -> None:
        """Keyframe ``kf_id`` (``n_features`` features) whose features ``cur_idx`` are the
        features ``prev_idx`` of the keyframe before (``None``: no correspondences)."""
        if not self.n_older:
            return
        link = np.full(n_features, -1, dtype=np.int64)
        if prev_idx is not None:
            link[cur_idx] = prev_idx
        self._links[kf_id] = link
        self._links.pop(kf_id - self.n_older - 2, None)

    def older(self, kfs: dict[int, Keyframe], map_start: int, prev: Keyframe,
              kf_i: np.ndarray) -> list[tuple[Keyframe, np.ndarray]] | None:
        """The keyframes before ``prev`` (nearest first, up to ``n_older``, from
        ``map_start`` on) with the index there of the features ``kf_i`` of ``prev`` (-1:
        none); ``None`` with ``n_older`` 0."""
        if not self.n_older:
            return None
        out = []
        idx, kf = np.asarray(kf_i, dtype=np.int64), prev
        for _ in range(self.n_older):
            link = self._links.get(kf.id)
            older = kfs.get(kf.id - 1)
            if link is None or older is None or older.id < map_start or not len(older.xy):
                break
            # features added after the keyframe was made (KLT top-up) have no link
            ok = (idx >= 0) & (idx < len(link))
            idx = np.where(ok, link[np.where(ok, idx, 0)], -1)
            if not (idx >= 0).any():
                break
            out.append((older, idx))
            kf = older
        return out

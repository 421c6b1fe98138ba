"""Geometric verification of a retrieved map frame: ratio-test matches, essential-matrix
inliers and the relative pose (vo.pose.relative_pose), so a wrong retrieval is rejected."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.matching import DescriptorMatcher
from vo.pose import rotation_parallax


@dataclass(frozen=True)
class Verification:
    """Query camera relative to the map camera: ``R``, ``t`` map -> query (x_q = R x_m + t,
    ``t`` unit length when ``kind == "ok"``, zero for ``rotation``). ``inliers`` counts the
    essential-matrix inliers among ``matches`` ratio-test matches; ``ok`` = at least the
    required inliers. ``q_idx`` / ``m_idx``: the inlier feature indices."""

    ok: bool
    inliers: int
    matches: int
    R: np.ndarray
    t: np.ndarray
    kind: str
    q_idx: np.ndarray
    m_idx: np.ndarray
    parallax_px: float = float("inf")   # median rotation-compensated flow of the inliers

    @property
    def view_angle_deg(self) -> float:
        """Angle between the two cameras' optical axes (from the relative rotation)."""
        return float(np.degrees(np.arccos(np.clip(self.R[2, 2], -1.0, 1.0))))

    @staticmethod
    def rejected(matches: int = 0) -> Verification:
        z = np.zeros(0, dtype=np.int64)
        return Verification(False, 0, matches, np.eye(3), np.zeros(3), "failed", z, z.copy())


def to_camera_pixels(xy: np.ndarray, K_from: np.ndarray, K_to: np.ndarray) -> np.ndarray:
    """Undistorted pixels of one pinhole ``K_from`` re-expressed in another ``K_to``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if np.allclose(K_from, K_to):
        return xy
    h = np.column_stack((xy, np.ones(len(xy))))
    p = (K_to @ np.linalg.inv(K_from) @ h.T).T
    return p[:, :2] / p[:, 2:3]


def verify_pair(q_xy: np.ndarray, q_desc: np.ndarray, m_xy: np.ndarray, m_desc: np.ndarray,
                K: np.ndarray, K_map: np.ndarray | None = None, ratio: float = 0.7,
                min_inliers: int = 20, ransac_px: float = 1.5,
                min_parallax_px: float = 1.0) -> Verification:
    """Verify one (query, map frame) pair from undistorted keypoints and descriptors.

    ``K`` is the query's pinhole matrix, ``K_map`` the map frame's (default: the same).
    ``kind`` is ``rotation`` (t = 0) when the rotation-compensated median flow of the inliers is
    below ``min_parallax_px``: the translation direction is then not observable.
    """
    m = DescriptorMatcher("bf", binary=False, ratio=ratio, mutual=True).match(q_desc, m_desc)
    if len(m) < max(8, min_inliers):
        return Verification.rejected(len(m))
    pq = np.asarray(q_xy, dtype=np.float64)[m.query_idx]
    pm = np.asarray(m_xy, dtype=np.float64)[m.train_idx]
    if K_map is not None:
        pm = to_camera_pixels(pm, K_map, K)
    still = np.linalg.norm(pq - pm, axis=1) < ransac_px
    if still.mean() > 0.5:
        # (nearly) the same view: the essential matrix is degenerate without motion, and the
        # matches that did not move are the inliers (no rotation, no translation)
        n_in = int(still.sum())
        return Verification(n_in >= min_inliers, n_in, len(m), np.eye(3), np.zeros(3),
                            "rotation", m.query_idx[still], m.train_idx[still], 0.0)
    E, mask = cv2.findEssentialMat(pm, pq, K, method=cv2.USAC_MAGSAC, prob=0.999,
                                   threshold=ransac_px)
    if E is None or mask is None or E.shape != (3, 3):
        return Verification.rejected(len(m))
    inl = mask.ravel() > 0
    # the score is the essential-matrix inlier count: the chirality check of recoverPose
    # halves it for near-pure rotations (TUM fr1/rpy: 96 -> 18 for a 3.6 deg pair), where the
    # matches are right but the translation is unobservable
    n_in = int(inl.sum())
    _, R, t, _ = cv2.recoverPose(E, pm, pq, K, mask=mask.copy())
    t = t.ravel() / max(float(np.linalg.norm(t)), 1e-12)
    par = float(np.median(rotation_parallax(pm[inl], pq[inl], R, K))) if n_in else 0.0
    kind = "ok" if par >= min_parallax_px else "rotation"
    if kind == "rotation":
        t = np.zeros(3)
    return Verification(n_in >= min_inliers, n_in, len(m), R, t, kind, m.query_idx[inl],
                        m.train_idx[inl], par)

"""Query a geo-tagged map: VLAD top candidates, geometric verification, re-ranking by inlier
count, and the query's position in the map's frame from the verified candidates."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from retrieval import RetrievalError
from retrieval.config import RetrievalConfig
from retrieval.index import VectorIndex
from retrieval.mapfile import GeoMap
from retrieval.threads import single_blas
from retrieval.verify import Verification, verify_pair
from vo.camera import PinholeCamera

QUERY_FIELDS = ("verify_top", "rerank", "ratio", "min_inliers", "ransac_px")


@dataclass(frozen=True)
class Candidate:
    map_row: int          # row in the map
    map_frame: int        # the map frame's source index
    distance: float       # descriptor-space distance of the global vectors
    verification: Verification

    @property
    def inliers(self) -> int:
        return self.verification.inliers if self.verification.ok else 0


@dataclass(frozen=True)
class QueryResult:
    candidates: tuple[Candidate, ...]       # best first: verified by inliers, then the rest
    position: np.ndarray | None              # metres in the map's frame, None if none verified
    n_verified: int

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


class MapLocaliser:
    """Retrieval against one map. ``verify_top`` candidates of the index are verified; the
    verified ones (``min_inliers``) come first, most inliers first."""

    def __init__(self, gm: GeoMap, camera: PinholeCamera, index: str | None = None,
                 cfg: RetrievalConfig | None = None) -> None:
        if (camera.width, camera.height) != (gm.camera.width, gm.camera.height) and \
                gm.camera.width and camera.width:
            raise RetrievalError(f"query images are {camera.width}x{camera.height}, the map's "
                                 f"{gm.camera.width}x{gm.camera.height}")
        self.gm = gm
        # query-time settings (verification, re-ranking) are this kartvo's defaults unless
        # given; the map keeps only what its vectors depend on
        self.cfg = cfg or dataclasses.replace(gm.config, **{
            f: getattr(RetrievalConfig(), f) for f in QUERY_FIELDS})
        self.camera = camera.undistorted()
        self.index: VectorIndex = gm.index(index)

    def query(self, xy: np.ndarray, desc: np.ndarray, k: int = 3) -> QueryResult:
        """``xy``: undistorted pixels of the query's features, ``desc`` their descriptors."""
        cfg = self.cfg
        with single_blas():
            v = self.gm.encoder.encode(desc)
            dist, top = self.index.query(v, max(k, cfg.verify_top))
            K, Km = self.camera.K, self.gm.camera.K
            cands = []
            for j, (d, r) in enumerate(zip(dist[0], top[0], strict=True)):
                if j < cfg.verify_top:
                    mxy, mdesc = self.gm.features(int(r))
                    ver = verify_pair(xy, desc, mxy, mdesc, K, Km, cfg.ratio, cfg.min_inliers,
                                      cfg.ransac_px)
                else:
                    ver = Verification.rejected()
                cands.append(Candidate(int(r), int(self.gm.frame[r]), float(d), ver))
        if cfg.rerank == "view":
            def key(i: int) -> tuple:
                v = cands[i].verification
                return (not v.ok, v.view_angle_deg if v.ok else 0.0, i)
        else:
            def key(i: int) -> tuple:
                return (-cands[i].inliers, i)
        order = sorted(range(len(cands)), key=key)
        cands = [cands[i] for i in order]
        verified = [c for c in cands if c.verification.ok]
        pos, from_rays = self._position(verified)
        if cfg.rerank == "position" and verified:
            if from_rays:
                # the rays' intersection is accurate to centimetres (UTrack lap 2: median
                # 0.05 m) where the inlier count favours frames a few metres behind the query
                # that see the same scene: the verified frames nearest to it come first
                d = np.linalg.norm(self.gm.position[[c.map_row for c in verified]] - pos,
                                   axis=1)
            else:
                # no usable intersection: the least rotation-compensated parallax means the
                # smallest baseline, i.e. the nearest map frame
                d = np.array([c.verification.parallax_px for c in verified])
            verified = [verified[i] for i in np.argsort(d, kind="stable")]
            cands = verified + [c for c in cands if not c.verification.ok]
        return QueryResult(tuple(cands[:max(k, 1)]), pos, len(verified))

    def position(self, verified: list[Candidate], top: int = 5) -> np.ndarray | None:
        return self._position(verified, top)[0]

    def _position(self, verified: list[Candidate], top: int = 5
                  ) -> tuple[np.ndarray | None, bool]:
        """The query camera's centre in the map's frame from the best verified map frames.

        Where the map frames' orientations are known and at least two of them give a
        translation direction, the rays from their centres towards the query (direction
        ``R_wc_map @ -R^T t``) are intersected in the least-squares sense; the intersection is
        kept when the rays cross at an angle (smallest eigenvalue of sum(I - d d^T) >= 0.05),
        lies in front of every ray and within 5 m of the nearest map frame. Otherwise: the
        position of the verified map frame with the least rotation-compensated parallax."""
        if not verified:
            return None, False
        best = verified[:top]
        # fallback: the verified frame with the least parallax (the smallest baseline)
        near = min(best, key=lambda c: c.verification.parallax_px)
        p0 = self.gm.position[near.map_row]
        A, b, rays = np.zeros((3, 3)), np.zeros(3), []
        for c in best:
            v = c.verification
            Rw = self.gm.R_wc[c.map_row]
            if v.kind != "ok" or not np.isfinite(Rw).all():
                continue
            d = Rw @ (-v.R.T @ v.t)
            d /= np.linalg.norm(d)
            P = np.eye(3) - np.outer(d, d)
            w = float(c.inliers)
            A += w * P
            b += w * P @ self.gm.position[c.map_row]
            rays.append((self.gm.position[c.map_row], d))
        if len(rays) >= 2:
            ev = np.linalg.eigvalsh(A / A.trace() * 3.0)
            if ev[0] >= 0.05:
                x = np.linalg.solve(A, b)
                if all(float((x - c0) @ d) > 0 for c0, d in rays) and \
                        np.linalg.norm(x - p0) <= 5.0:
                    return x, True
        return p0.copy(), False

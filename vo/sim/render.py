"""Fast renderer of the synthetic world for one camera (vectorised numpy + OpenCV only).

Per camera, everything that does not change per frame is precomputed for the camera's mount in
a "canonical" body frame that only yaws (no pitch/roll vibration): each pixel's ray azimuth
relative to the heading and its slope ``t = tan(elevation)``. Per frame:

1. Ground (pixels looking down): the ground plane is a homography of the top-down atlas, so
   ``cv2.warpPerspective`` of the atlas in a few row bands, each from the mip level that suits its
   distance, times the 2.5 mm grain tile (``BORDER_WRAP``) close to the camera.
2. Walls: a 1-D table over azimuth bins of the nearest wall hit (distance ``r``, atlas column) is
   built by rasterising the wall segments into the bins (a 1-D z-buffer); one ``cv2.remap`` spreads
   it to the pixels; the wall height seen by a pixel is ``z = h + r t``, so a second ``cv2.remap``
   into the wall atlas (column, row(z)) gives the colour; ``z < 0`` is ground, above the atlas sky.
3. Vibration: the canonical view (rendered with a small margin) is warped by the rotation
   homography ``K R_actual^T R_canonical K_c^-1`` to the actual, shaken camera.
"""

from __future__ import annotations

import cv2
import numpy as np

from vo.camera import PinholeCamera
from vo.sim.rig import CameraSpec, rot_z
from vo.sim.walls import WALL_RES, ZMAX
from vo.sim.world import DETAIL_RES, DETAIL_SIZE, GROUND_RES, World

BIN_PX = 0.75       # azimuth bin width in pixels (of the camera's focal length)
FAR = 1.0e3         # distance used where no wall is hit


def _levels_for(fp: np.ndarray, res: float, n: int) -> np.ndarray:
    return np.clip(np.floor(np.log2(np.maximum(fp, 1e-9) / res) + 0.5), 0, n - 1).astype(int)


def _bands(levels: np.ndarray, valid: np.ndarray) -> list[tuple[int, int, int]]:
    out: list[tuple[int, int, int]] = []
    for r in range(len(levels)):
        if not valid[r]:
            continue
        if out and out[-1][1] == r and out[-1][2] == levels[r]:
            out[-1] = (out[-1][0], r + 1, levels[r])
        else:
            out.append((r, r + 1, int(levels[r])))
    return out


def _R_OPT0_YAW(yaw_deg: float) -> np.ndarray:  # noqa: N802
    """Camera → body rotation of an upright camera (no pitch, no roll) yawed by ``yaw_deg``."""
    from vo.sim.rig import _R_BODY_OPT0

    return rot_z(np.radians(yaw_deg)) @ _R_BODY_OPT0


def _bounding_camera(c: PinholeCamera, R_mount: np.ndarray, R_can: np.ndarray, margin: int
                     ) -> PinholeCamera:
    """The upright canonical camera (focal lengths of ``c``) whose image holds every ray of
    ``c`` mounted at ``R_mount``, plus ``margin`` px all round (for the vibration)."""
    u = np.concatenate((np.arange(c.width), np.full(c.height, c.width - 1), np.arange(c.width),
                        np.zeros(c.height))).astype(np.float64)
    v = np.concatenate((np.zeros(c.width), np.arange(c.height), np.full(c.width, c.height - 1),
                        np.arange(c.height))).astype(np.float64)
    rays = np.column_stack(((u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u)))
    rc = rays @ (R_can.T @ R_mount).T
    x = c.fx * rc[:, 0] / rc[:, 2]
    y = c.fy * rc[:, 1] / rc[:, 2]
    x0, x1 = np.floor(x.min()) - margin - 1, np.ceil(x.max()) + margin + 1
    y0, y1 = np.floor(y.min()) - margin - 1, np.ceil(y.max()) + margin + 1
    return PinholeCamera(c.fx, c.fy, -x0, -y0, int(x1 - x0) + 1, int(y1 - y0) + 1)


class CameraRenderer:
    """Renders one camera of the rig. ``margin`` px are added around the canonical view so the
    vibration warp never looks outside it."""

    UPRIGHT_MAX_DEG = 15.0  # cameras pitched less than this are rendered upright (per column)

    def __init__(self, world: World, spec: CameraSpec, margin: int = 0) -> None:
        self.world = world
        self.spec = spec
        self.cam = spec.camera
        self.margin = m = int(margin)
        c = spec.camera
        self.K = c.K
        self.R_mount = spec.R_body_cam
        # A near-upright camera is rendered as an exactly upright view (mount pitch and roll
        # removed, applied by the final rotation warp): then every image column is one azimuth
        # and the wall lookup is per column, not per pixel.
        self.upright = abs(spec.pitch_deg) <= self.UPRIGHT_MAX_DEG and abs(spec.roll_deg) <= 5.0
        if self.upright:
            self.R_bc = _R_OPT0_YAW(spec.yaw_deg)
            self.can = _bounding_camera(c, self.R_mount, self.R_bc, m)
        else:
            self.R_bc = self.R_mount
            self.can = PinholeCamera(c.fx, c.fy, c.cx + m, c.cy + m, c.width + 2 * m,
                                     c.height + 2 * m)
        self.Kc = self.can.K
        W, H = self.can.width, self.can.height
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        rays = np.stack(((u - self.can.cx) / c.fx, (v - self.can.cy) / c.fy, np.ones_like(u)),
                        -1)
        d = rays @ self.R_bc.T  # body-yaw frame
        hor = np.hypot(d[..., 0], d[..., 1])
        alpha = np.arctan2(d[..., 1], d[..., 0])
        t = d[..., 2] / np.maximum(hor, 1e-9)
        self.t = t.astype(np.float32)
        step = BIN_PX / c.fx
        self.a_min = float(alpha.min()) - 4 * step
        self.a_step = step
        self.n_bins = int(np.ceil((float(alpha.max()) + 4 * step - self.a_min) / step)) + 1
        bins = ((alpha - self.a_min) / step).astype(np.float32)
        self.bin_map = np.ascontiguousarray(np.stack((bins, np.zeros_like(bins)), -1))
        self.bin_cols = np.ascontiguousarray(bins[0])  # upright: the same in every row
        bi = np.clip(np.round(bins).astype(np.int64), 0, self.n_bins - 1).ravel()
        cols = np.broadcast_to(np.arange(W), (H, W)).ravel()
        self.bin_col_min = np.full(self.n_bins, W, np.int64)
        self.bin_col_max = np.full(self.n_bins, -1, np.int64)
        np.minimum.at(self.bin_col_min, bi, cols)
        np.maximum.at(self.bin_col_max, bi, cols)
        # bins no pixel falls in (beyond the image) take their neighbours' range
        have = self.bin_col_max >= 0
        idx = np.maximum.accumulate(np.where(have, np.arange(self.n_bins), 0))
        self.bin_col_min, self.bin_col_max = self.bin_col_min[idx], self.bin_col_max[idx]
        self.t_row_max = t.max(axis=1)
        self.t_row_min = t.min(axis=1)
        self.tw_neg = (-self.t / WALL_RES).astype(np.float32)
        # ground bands by distance (footprint from the row's middle pixel at the mount height)
        h = spec.z
        tm = t[:, W // 2]
        r_g = np.where(tm < -1e-6, h / np.maximum(-tm, 1e-9), np.inf)
        fp = np.where(np.isfinite(r_g), r_g ** 1.5 / (c.fy * np.sqrt(h)), np.inf)
        self._fp = fp
        self.atlas_rows = world.wall_atlas.shape[0]

    # ------------------------------------------------------------------------------------------
    def _wall_table(self, C: np.ndarray, yaw: float, props: bool) -> np.ndarray:
        """(1, bins, 3) float32: distance, atlas column and top height of the nearest wall
        (``props=False``) or the nearest small object (``props=True``) along each azimuth bin."""
        w = self.world.walls
        sel = w.prop if props else ~w.prop
        wa, wb, u0, du, top = w.a[sel], w.b[sel], w.u0[sel], w.du[sel], w.top[sel]
        rel_a, rel_b = wa - C[:2], wb - C[:2]
        ang_a = np.arctan2(rel_a[:, 1], rel_a[:, 0]) - yaw
        ang_b = np.arctan2(rel_b[:, 1], rel_b[:, 0]) - yaw
        mid = self.a_min + self.n_bins * self.a_step / 2
        ang_a = np.angle(np.exp(1j * (ang_a - mid))) + mid
        span = np.angle(np.exp(1j * (ang_b - ang_a)))
        ang_b = ang_a + span
        ba, bb = (ang_a - self.a_min) / self.a_step, (ang_b - self.a_min) / self.a_step
        lo = np.ceil(np.minimum(ba, bb)).astype(np.int64)
        hi = np.floor(np.maximum(ba, bb)).astype(np.int64)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, self.n_bins - 1)
        cnt = np.maximum(hi - lo + 1, 0)
        table = np.zeros((1, self.n_bins, 3), np.float32)
        table[..., 0] = FAR
        total = int(cnt.sum())
        if total == 0:
            return table
        seg = np.repeat(np.arange(len(cnt)), cnt)
        start = np.repeat(np.cumsum(cnt) - cnt, cnt)
        b = np.repeat(lo, cnt) + (np.arange(total) - start)
        phi = yaw + self.a_min + b * self.a_step
        ex, ey = np.cos(phi), np.sin(phi)
        A = rel_a[seg]
        D = (wb - wa)[seg]
        den = ex * D[:, 1] - ey * D[:, 0]
        den = np.where(np.abs(den) < 1e-12, 1e-12, den)
        r = (A[:, 0] * D[:, 1] - A[:, 1] * D[:, 0]) / den
        lam = (A[:, 0] * ey - A[:, 1] * ex) / den
        ok = (r > 0.02) & (lam >= -1e-6) & (lam <= 1 + 1e-6)
        if not ok.any():
            return table
        b, r, lam, seg = b[ok], r[ok], np.clip(lam[ok], 0, 1), seg[ok]
        order = np.lexsort((r, b))
        b, r, lam, seg = b[order], r[order], lam[order], seg[order]
        first = np.concatenate(([True], b[1:] != b[:-1]))
        b, r, lam, seg = b[first], r[first], lam[first], seg[first]
        table[0, b, 0] = r
        table[0, b, 1] = u0[seg] + lam * du[seg]
        table[0, b, 2] = top[seg]
        return table

    def render_canonical(self, C: np.ndarray, yaw: float) -> np.ndarray:
        """The view of a camera at centre ``C`` (world) on a body with heading ``yaw`` (no
        pitch/roll), size of the canonical (margin-padded) camera."""
        world = self.world
        W, H = self.can.width, self.can.height
        h = float(C[2])
        table = self._wall_table(C, yaw, props=False)
        hits = table[0, :, 0]
        r_min = float(hits.min())
        r_max = float(hits.max())
        # rows that may show a wall (t > -h / r_min somewhere) and rows that may show ground
        wall_last = np.nonzero(self.t_row_max > -h / max(r_min, 1e-3))[0]
        wall_end = int(wall_last[-1]) + 1 if len(wall_last) else 0
        g_rows = np.nonzero(self.t_row_min < -h / max(r_max, 1e-3))[0]
        g_start = int(g_rows[0]) if len(g_rows) else H
        out = np.empty((H, W, 3), np.uint8)
        # ---- ground
        if g_start < H:
            R0 = rot_z(yaw) @ self.R_bc
            Rt = R0.T
            Hg = self.Kc @ np.column_stack((Rt[:, 0], Rt[:, 1], -Rt @ C))
            valid = np.zeros(H, bool)
            valid[g_start:] = True
            fp = self._fp
            lv = _levels_for(fp, GROUND_RES, len(world.ground))
            for r0, r1, lev in _bands(lv, valid):
                T = np.array([[1, 0, 0], [0, 1, -r0], [0, 0, 1.0]])
                M = T @ Hg @ world.ground_A(lev)
                cv2.warpPerspective(world.ground[lev], M, (W, r1 - r0), dst=out[r0:r1],
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            # grain close to the camera
            ld = _levels_for(fp, DETAIL_RES, 8)
            dvalid = valid & (ld < len(world.detail))
            period = DETAIL_RES * DETAIL_SIZE
            ox, oy = np.floor(C[0] / period) * period, np.floor(C[1] / period) * period
            for r0, r1, lev in _bands(ld, dvalid):
                f = 2 ** lev
                res = DETAIL_RES * f
                off = (f - 1) / 2 * DETAIL_RES
                A = np.array([[res, 0, ox + off], [0, res, oy + off], [0, 0, 1.0]])
                T = np.array([[1, 0, 0], [0, 1, -r0], [0, 0, 1.0]])
                g = cv2.warpPerspective(world.detail[lev], T @ Hg @ A, (W, r1 - r0),
                                        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                band = out[r0:r1]
                cv2.multiply(band, cv2.cvtColor(g, cv2.COLOR_GRAY2BGR), dst=band, scale=1 / 128)
        # ---- walls and sky
        if wall_end > 0:
            e = wall_end
            # one remap spreads (atlas column, distance) to the pixels; the distance channel is
            # then turned in place into the atlas row of height z = h + r t, and the result is
            # used directly as a two-channel map
            if self.upright:  # one azimuth per column: interpolate the table per column
                xb = np.arange(self.n_bins, dtype=np.float32)
                r_col = np.interp(self.bin_cols, xb, table[0, :, 0]).astype(np.float32)
                u_col = np.interp(self.bin_cols, xb, table[0, :, 1]).astype(np.float32)
                rc = np.empty((e, W, 2), np.float32)
                rc[..., 0] = u_col[None, :]
                my = rc[..., 1]
                np.multiply(self.tw_neg[:e], r_col[None, :], out=my)
            else:
                tab = np.ascontiguousarray(table[..., 1::-1])
                rc = cv2.remap(tab, self.bin_map[:e], None, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
                my = rc[..., 1]
                np.multiply(my, self.tw_neg[:e], out=my)
            my += (ZMAX - h) / WALL_RES
            sky = tuple(float(x) for x in world.sky)
            if g_start < e:
                s0 = g_start
                gmask = (my[s0:] > self.atlas_rows - 0.5).astype(np.uint8)
                ground = out[s0:e].copy()
                cv2.remap(world.wall_atlas, rc, None, cv2.INTER_LINEAR, dst=out[:e],
                          borderMode=cv2.BORDER_CONSTANT, borderValue=sky)
                cv2.copyTo(ground, gmask, out[s0:e])
            else:
                cv2.remap(world.wall_atlas, rc, None, cv2.INTER_LINEAR, dst=out[:e],
                          borderMode=cv2.BORDER_CONSTANT, borderValue=sky)
        self._props(out, C, yaw, h)
        return out

    def _props(self, out: np.ndarray, C: np.ndarray, yaw: float, h: float) -> None:
        """Draw the small objects (poles, crates, cones …) over walls and ground: only pixels
        whose ray meets an object below its top, inside the objects' bounding box."""
        pt = self._wall_table(C, yaw, props=True)
        hit = np.nonzero(pt[0, :, 0] < FAR)[0]
        if len(hit) == 0:
            return
        r_near = float(pt[0, hit, 0].min())
        r_far = float(pt[0, hit, 0].max())
        top = float(pt[0, hit, 2].max())
        b0, b1 = int(hit[0]), int(hit[-1])
        c0 = int(self.bin_col_min[max(b0 - 1, 0):b1 + 2].min())
        c1 = int(self.bin_col_max[max(b0 - 1, 0):b1 + 2].max()) + 1
        t_lo, t_hi = -h / max(r_far, 1e-3), (top - h) / max(r_near, 1e-3)
        rows = np.nonzero((self.t_row_max >= t_lo) & (self.t_row_min <= t_hi))[0]
        if c1 <= c0 or len(rows) == 0:
            return
        r0, r1 = int(rows[0]), int(rows[-1]) + 1
        # a nearest-bin lookup: object edges stay crisp (no blend with the FAR of empty bins)
        bm = self.bin_map[r0:r1, c0:c1]
        rc = cv2.remap(pt, bm, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        z = h + rc[..., 0] * self.t[r0:r1, c0:c1]
        mask = ((z >= 0) & (z <= rc[..., 2])).astype(np.uint8)
        if not mask.any():
            return
        my = ((ZMAX - z) / WALL_RES).astype(np.float32)
        mx = np.ascontiguousarray(rc[..., 1])
        img = cv2.remap(self.world.wall_atlas, mx, my, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        roi = out[r0:r1, c0:c1]
        cv2.copyTo(img, mask, roi)

    def render(self, C: np.ndarray, yaw: float, R_actual: np.ndarray | None = None) -> np.ndarray:
        """The image of the camera at world centre ``C``, body heading ``yaw`` and actual
        camera-to-world rotation ``R_actual`` (None = no vibration: canonical rotation)."""
        img = self.render_canonical(np.asarray(C, dtype=np.float64), float(yaw))
        m = self.margin
        if R_actual is None:
            if not self.upright:
                if m == 0:
                    return img
                return np.ascontiguousarray(img[m:m + self.cam.height, m:m + self.cam.width])
            R_actual = rot_z(yaw) @ self.R_mount
        R0 = rot_z(yaw) @ self.R_bc
        Hm = self.K @ R_actual.T @ R0 @ np.linalg.inv(self.Kc)
        return cv2.warpPerspective(img, Hm, (self.cam.width, self.cam.height),
                                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

"""Lane-label ground truth against the painted lines' projection and the rendered pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.vo.sim_helpers import scene
from vo.sim.labels import boundary_s_d, project_world


def _seg_dist(uv: np.ndarray, seg: list[float]) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.array(seg[:2]), np.array(seg[2:])
    ab = b - a
    L = np.linalg.norm(ab)
    lam = (uv - a) @ ab / (L * L)
    perp = np.abs((uv - a) @ np.array([-ab[1], ab[0]])) / L
    return lam, perp


def _to_polyline(line: np.ndarray, i: int, p) -> float:
    """Distance from ``p`` to the polyline pieces next to its nearest vertex ``i``."""
    best = np.inf
    for j in (i - 1, i):
        if 0 <= j and j + 1 < len(line):
            a, b = line[j], line[j + 1]
            ab = b - a
            lam = np.clip((np.asarray(p) - a) @ ab / max(ab @ ab, 1e-12), 0, 1)
            best = min(best, float(np.linalg.norm(a + lam * ab - p)))
    return best


def reprojection_errors(sc, cam: str, frames) -> list[float]:
    spec = sc.spec(cam)
    d = sc.drive
    errs = []
    for i in frames:
        T = sc.camera_poses(cam)[i]
        labels = sc.lane_labels(i, cam)
        for side, seg in zip(("left", "right"), labels, strict=True):
            if seg is None:
                continue
            assert seg[1] >= seg[3]  # bottom point first
            ss, dd = boundary_s_d(sc.track, float(d.s[i]), d.sigma, d.lane, side)
            xy = sc.track.point(ss, dd)
            uv, z = project_world(T, spec.camera, np.column_stack((xy, np.zeros(len(xy)))))
            line = uv[z > 0.05]  # the projected painted line, in order along the track
            ia = int(np.argmin(np.linalg.norm(line - seg[:2], axis=1)))
            ib = int(np.argmin(np.linalg.norm(line - seg[2:], axis=1)))
            # both label ends lie on the line ...
            end_err = max(_to_polyline(line, ia, seg[:2]), _to_polyline(line, ib, seg[2:]))
            # ... and so does every line point between them
            part = line[min(ia, ib):max(ia, ib) + 1]
            assert len(part) > 10
            _, perp = _seg_dist(part, seg)
            errs.append(float(max(perp.max(), end_err)))
    return errs


@pytest.mark.parametrize("cam", ["centre", "left", "right"])
def test_labels_match_projected_line_points(cam):
    sc = scene()
    frames = [0, 12, 30, 40, 60, 100]  # straights and bends
    errs = reprojection_errors(sc, cam, frames)
    assert len(errs) >= len(frames)
    assert max(errs) <= 1.0, errs


def test_labels_on_reverse_direction_and_circuit():
    from vo.sim.scene import make_scene

    sc = make_scene(track="utrack", direction="cw", profile="zigzag", nuisances="none",
                    fps=10, speed=4, cameras="centre", max_frames=60)
    assert max(reprojection_errors(sc, "centre", [0, 25, 50])) <= 1.0
    sc = make_scene(track="circuit", nuisances="none", fps=10, speed=4, cameras="centre",
                    max_frames=200)
    assert max(reprojection_errors(sc, "centre", [0, 40, 90, 150])) <= 1.0


def test_rendered_line_centre_matches_label():
    """Row by row, the centroid of the painted line's brightness lies on the label (the error
    measured along the row, converted to the perpendicular distance)."""
    sc = scene()
    errs = []
    for i in (2, 5):  # on the first straight: long labels
        img = cv2.cvtColor(sc.render(i, "centre"), cv2.COLOR_BGR2GRAY).astype(np.float64)
        cam = sc.spec("centre").camera
        for seg in sc.lane_labels(i, "centre"):
            x1, y1, x2, y2 = seg
            for y in range(int(np.ceil(y2)) + 4, int(y1) - 4, 3):
                x = x1 + (x2 - x1) * (y - y1) / (y2 - y1)
                # expected line width in pixels at this row: 5 cm at the row's ground distance
                h = sc.camera_poses("centre")[i][2, 3]
                dist = h * cam.fy / max(y - cam.cy + 0.03 * cam.fy, 1.0)
                hw = int(np.ceil(0.05 * cam.fx / dist)) + 6
                lo, hi = int(x) - 2 * hw, int(x) + 2 * hw + 1
                if lo < 0 or hi >= cam.width:
                    continue
                row = img[y, lo:hi]
                w = np.clip(row - np.median(row) - 20, 0, None)
                if w.sum() < 50:
                    continue
                ex = abs(float((w * np.arange(lo, hi)).sum() / w.sum()) - x)
                errs.append(ex / np.hypot(1.0, (x2 - x1) / (y2 - y1)))  # perpendicular
    assert len(errs) > 40
    pct = np.percentile(errs, [50, 90, 100])
    assert pct[0] < 0.5 and pct[1] < 1.0, pct


def test_lateral_truth_and_profiles():
    sc = scene()
    lat = sc.lateral()
    assert np.all(np.abs(lat["lateral_offset_cm"]) < 4)
    assert np.allclose(lat["lane_width_cm"], 120.0)
    # counter-clockwise oval: the bends go left, so curvature (positive = right) is <= 0
    assert lat["curvature_1pm"].min() < -0.08 and lat["curvature_1pm"].max() < 1e-3
    from vo.sim.scene import make_scene

    z = make_scene(profile="zigzag", nuisances="none", fps=10, speed=4, cameras="centre")
    zl = z.lateral()
    assert 25 < np.abs(zl["lateral_offset_cm"]).max() <= 30.5
    # heading error follows the zigzag's slope: d(offset)/ds = 0.3 * 2pi/8 -> ~13 deg peak
    assert 8 < np.abs(zl["heading_error_deg"]).max() < 16
    # The logged steer is what the driven path demands (drive.py: kinematic bicycle, steer =
    # -atan(wheelbase * path curvature) / 25 deg, positive = right) plus a little human jitter:
    # check it against the curvature of the ground-truth path itself. Measured (zigzag, both
    # directions): correlation 0.999, mean |steer - ideal| 0.0058-0.0059 (the jitter); edge
    # profile 0.948-0.962 / 0.0094-0.0105; centred 0.994 / 0.0054.
    drv = z.drive
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(drv.xy, axis=0), axis=1))])
    kappa = np.gradient(np.unwrap(drv.yaw)) / np.gradient(s)      # > 0 = turning left
    ideal = -np.degrees(np.arctan(0.5 * kappa)) / 25.0
    sl = slice(5, -5)
    assert np.corrcoef(drv.steer[sl], ideal[sl])[0, 1] > 0.99
    assert np.mean(np.abs(drv.steer[sl] - ideal[sl])) < 0.015
    # On the sinusoidal zigzag (a straight stretch) the path curvature is -d2(offset)/ds2, so the
    # steer is in antiphase with the offset (steer left while the kart is right of centre,
    # measured -0.946 / -0.941 ccw / cw) and in quadrature with the heading error (-0.004 /
    # 0.023): a driver following this path does not steer against its heading error.
    assert np.corrcoef(drv.steer[sl], zl["lateral_offset_cm"][sl])[0, 1] < -0.9
    assert abs(np.corrcoef(drv.steer[sl], zl["heading_error_deg"][sl])[0, 1]) < 0.1

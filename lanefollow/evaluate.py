"""Evaluation of detections against labels (seed study Part 2, Sec. V-A).

MAPD (mean absolute perpendicular distance) of one boundary: the mean distance of the two
ground-truth end points to the detected (infinite) line, and of the two detected end points to
the ground-truth line, averaged (Eqs. 2-4). It tolerates segments of different length.

Per image and side: a boundary present in the labels and detected with MAPD <= threshold is a
true positive (TP); present but missed, or detected with MAPD above the threshold, a false
negative (FN, as in the seed study); absent but detected a false positive (FP); absent and not
detected a true negative (TN). An image is FP if any side is FP, else FN if any side is FN, else TP
if any side is TP, else TN, so the negatives (images with no boundary at all) are TN only when
nothing is detected in them. Precision = TP/(TP+FP), recall = TP/(TP+FN).

Lateral deviation (Eqs. 6-10): the kart sits at the image's bottom centre; the lane centre is the
midpoint of where the two detected lines meet the bottom row, and the lane width in cm over their
distance in pixels is the scale. Ideal steer from the kinematic bicycle model: delta = asin(L/R).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lanefollow import LaneError
from lanefollow.lines import Segment, point_line_distance, segment_x_at

LABELS_FORMAT = "kartvo-lane-labels/1"
DEFAULT_THRESHOLD_PX = 5.0


def mapd(gt: Segment, det: Segment) -> float:
    """MAPD of one detected segment against one ground-truth segment (px)."""
    g2d = point_line_distance(np.array([gt[0], gt[2]]), np.array([gt[1], gt[3]]), det).mean()
    d2g = point_line_distance(np.array([det[0], det[2]]), np.array([det[1], det[3]]), gt).mean()
    return float(0.5 * (g2d + d2g))


@dataclass
class Confusion:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    def add(self, cell: str) -> None:
        setattr(self, cell, getattr(self, cell) + 1)


@dataclass
class EvalResult:
    images: Confusion = field(default_factory=Confusion)
    sides: dict[str, Confusion] = field(default_factory=lambda: {"left": Confusion(),
                                                                  "right": Confusion()})
    mapd: dict[str, list[float]] = field(default_factory=lambda: {"left": [], "right": []})
    per_image: list[dict[str, Any]] = field(default_factory=list)
    threshold: float = DEFAULT_THRESHOLD_PX

    def mapd_mean(self, side: str | None = None) -> float:
        vals = self.mapd[side] if side else self.mapd["left"] + self.mapd["right"]
        return float(np.mean(vals)) if vals else math.nan

    def summary(self) -> dict[str, float | int]:
        c = self.images
        return {"images": c.tp + c.fp + c.fn + c.tn, "TP": c.tp, "FP": c.fp, "FN": c.fn,
                "TN": c.tn, "precision": round(c.precision, 4), "recall": round(c.recall, 4),
                "F1": round(c.f1, 4), "MAPD_left": round(self.mapd_mean("left"), 3),
                "MAPD_right": round(self.mapd_mean("right"), 3),
                "MAPD": round(self.mapd_mean(), 3), "threshold_px": self.threshold}

    def table(self) -> str:
        c = self.images
        s = self.summary()
        lines = [f"confusion matrix (images, MAPD threshold {self.threshold:g} px)",
                 "                   detected+  detected-",
                 f"  boundary present  TP {c.tp:6d}  FN {c.fn:6d}",
                 f"  no boundary       FP {c.fp:6d}  TN {c.tn:6d}",
                 f"precision {s['precision']:.4f}  recall {s['recall']:.4f}  F1 {s['F1']:.4f}",
                 f"MAPD left {s['MAPD_left']:.3f} px ({len(self.mapd['left'])} lines)  "
                 f"right {s['MAPD_right']:.3f} px ({len(self.mapd['right'])} lines)  "
                 f"mean {s['MAPD']:.3f} px"]
        for side in ("left", "right"):
            sc = self.sides[side]
            lines.append(f"  {side:5s} lines: TP {sc.tp} FP {sc.fp} FN {sc.fn} TN {sc.tn}")
        return "\n".join(lines)


def _side_cell(gt: Segment | None, det: Segment | None, threshold: float,
               ) -> tuple[str, float | None]:
    if gt is None:
        return ("fp", None) if det is not None else ("tn", None)
    if det is None:
        return "fn", None
    m = mapd(gt, det)
    return ("tp", m) if m <= threshold else ("fn", m)


def evaluate(labels: list[dict[str, Any]], detections: dict[str, dict[str, Any]],
             threshold: float = DEFAULT_THRESHOLD_PX) -> EvalResult:
    """Confusion matrix and MAPD of ``detections`` (file -> entry) over ``labels`` entries."""
    res = EvalResult(threshold=threshold)
    for lab in labels:
        det = detections.get(lab["file"], {})
        cells = {}
        for side in ("left", "right"):
            gt = _seg(lab.get(side))
            d = _seg(det.get(side))
            cell, m = _side_cell(gt, d, threshold)
            cells[side] = (cell, m)
            res.sides[side].add(cell)
            if cell == "tp" and m is not None:
                res.mapd[side].append(m)
        kinds = {c for c, _ in cells.values()}
        image_cell = ("fp" if "fp" in kinds else "fn" if "fn" in kinds
                      else "tp" if "tp" in kinds else "tn")
        res.images.add(image_cell)
        res.per_image.append({"file": lab["file"], "cell": image_cell,
                              **{f"mapd_{s}": cells[s][1] for s in cells},
                              **{f"{s}": cells[s][0] for s in cells}})
    return res


def _seg(v: Any) -> Segment | None:
    if v is None:
        return None
    if len(v) != 4:
        raise LaneError(f"a boundary must be [x1, y1, x2, y2], got {v!r}")
    return tuple(float(x) for x in v)  # type: ignore[return-value]


def load_labels(path: str | Path) -> tuple[list[dict[str, Any]], Path]:
    """Entries of a ``kartvo-lane-labels/1`` file (``images`` plus ``negatives`` as entries with
    both sides null) and the folder their ``file`` paths are relative to."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise LaneError(f"cannot read lane labels: {e}", p) from None
    if not isinstance(data, dict) or data.get("format") != LABELS_FORMAT:
        raise LaneError(f"not a {LABELS_FORMAT} file", p)
    base = p.parent
    # a recording's groundtruth/lanes_<cam>.json names files relative to the recording root
    if base.name == "groundtruth" and (base.parent / "recording.json").exists():
        base = base.parent
    entries = []
    for e in data.get("images", []):
        if "file" not in e:
            raise LaneError("an image entry has no 'file'", p)
        entries.append(e)
    for n in data.get("negatives", []):
        f = n if isinstance(n, str) else n.get("file")
        entries.append({"file": f, "left": None, "right": None, "negative": True,
                        **({} if isinstance(n, str) else
                           {k: n[k] for k in ("width", "height") if k in n})})
    return entries, base


def lateral_deviation_cm(left: Segment | None, right: Segment | None, width: int, height: int,
                         lane_width_cm: float) -> float | None:
    """Kart offset from the lane centre in cm (> 0: right of centre), None without both lines."""
    if left is None or right is None:
        return None
    y = height - 1.0
    xl, xr = segment_x_at(left, y), segment_x_at(right, y)
    lane_px = xr - xl
    if lane_px <= 1.0:
        return None
    centre = 0.5 * (xl + xr)
    kart = (width - 1) / 2.0
    return float((kart - centre) * lane_width_cm / lane_px)


def ideal_steer(curvature_1pm: np.ndarray, wheelbase_m: float, max_wheel_angle_deg: float,
                ) -> np.ndarray:
    """Bicycle-model steer delta = asin(L / R) = asin(L * kappa) (seed Part 2, Eq. 5), as a
    fraction of the maximum wheel angle. ``curvature_1pm`` > 0 where the lane bends RIGHT as the
    kart drives it (the convention of a recording's groundtruth/lateral.csv), so it has our
    steering sign (positive = right)."""
    k = np.asarray(curvature_1pm, dtype=np.float64)
    delta = np.arcsin(np.clip(wheelbase_m * k, -1.0, 1.0))
    return np.clip(delta / math.radians(max_wheel_angle_deg), -1.0, 1.0)


def ego_segments_from_instances(mask: np.ndarray, tol_px: float = 1.0, min_rows: int = 10,
                                ) -> dict[str, Segment | None]:
    """Ego-lane labels from a lane instance mask (one grey level per lane marking, 0 = none;
    e.g. TuSimple's rasterised lanes) by the labelling rule of
    ``../shared/data/lanes_udacity_p1/LABELS.md``: on each side of the image's bottom centre
    the marking nearest to it (where its lower part, extended, meets the bottom row), as ONE
    straight segment over its near part: from its lowest row up as far as a quadratic through
    the row centres stays within ``tol_px`` of the line (bottom point first)."""
    h, w = mask.shape[:2]
    cx = (w - 1) / 2.0
    found: dict[str, tuple[float, Segment] | None] = {"left": None, "right": None}
    for v in np.unique(mask):
        if v == 0:
            continue
        ys, xs = np.nonzero(mask == v)
        rows = np.unique(ys)
        if rows.size < min_rows:
            continue
        sums = np.bincount(ys, weights=xs, minlength=h)[rows]
        cnt = np.bincount(ys, minlength=h)[rows]
        cen = sums / cnt
        y = rows[::-1].astype(np.float64)      # near (bottom) row first
        x = cen[::-1]
        n0 = max(min_rows, int(0.05 * h))
        if y.size < n0:
            continue
        a = np.polyfit(y[:n0], x[:n0], 1)
        xb = float(np.polyval(a, h - 1.0))
        side = "left" if xb < cx else "right"
        # the quadratic through a few rows of rasterised (staircase) centres is noise: the test
        # starts at 10 % of the height (measured on TuSimple: 36 rows deviate 1.0-1.15 px on
        # lines that stay within 0.2 px over 200 rows)
        k = max(min_rows, int(0.1 * h))
        best = None
        while k <= y.size:
            a = np.polyfit(y[:k], x[:k], 1)
            q = np.polyfit(y[:k], x[:k], 2)
            yy = np.linspace(y[k - 1], y[0], 20)
            if np.max(np.abs(np.polyval(q, yy) - np.polyval(a, yy))) > tol_px:
                break
            best = a, k
            k += max(1, k // 10)
        if best is None:
            continue
        a, k = best
        seg = (float(np.polyval(a, y[0])), float(y[0]), float(np.polyval(a, y[k - 1])),
               float(y[k - 1]))
        dist = abs(xb - cx)
        if found[side] is None or dist < found[side][0]:  # type: ignore[index]
            found[side] = (dist, seg)
    return {s: (None if f is None else f[1]) for s, f in found.items()}


def drive_start(manual: np.ndarray) -> int:
    """Index of the first frame with a non-zero logged steer: the operator's first steer
    command. Frames before it (a Donkeycar tub's start shows the operator at the laptop) are
    no driving; 0 when the log never steers."""
    nz = np.flatnonzero(np.nan_to_num(np.asarray(manual, dtype=np.float64)) != 0)
    return int(nz[0]) if nz.size else 0


def sign_agreement(derived: np.ndarray, manual: np.ndarray, steered: np.ndarray,
                   clear: float = 0.5, start: int = 0) -> tuple[float, int]:
    """(share of frames from ``start`` with ``|manual| >= clear`` whose derived steer has the
    manual's sign, their count). A frame without a steer (``steered`` False: the follower
    stopped, or the value is not finite) counts as a miss."""
    d = np.asarray(derived, dtype=np.float64)
    m = np.asarray(manual, dtype=np.float64)
    sel = np.abs(np.nan_to_num(m)) >= clear
    sel[:start] = False
    ok = np.asarray(steered, bool) & np.isfinite(d) & (np.sign(np.nan_to_num(d)) == np.sign(m))
    n = int(sel.sum())
    return (float(ok[sel].mean()) if n else math.nan), n

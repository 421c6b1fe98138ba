"""Lane boundaries of one image: candidate lines -> sides -> filters with iterative threshold
refinement -> inner cluster -> merge -> sub-pixel marking fit (seed study Part 2, Fig. 7).

Order of the filters (as in the follow-up study): first the side of each line by the sign of its
slope, then the positional filter (a left boundary lies at least ``side_fraction`` in the left
half), then slope (angle) and intercept thresholds, each tried in a narrow band first and widened
step by step up to a maximum; a side with no survivor at the widest band has no boundary in this
frame. Survivors at or inside the mean intercept (towards the image centre) are kept, which drops
near-by parallel edges such as the far edge of the marking, road edges and barrier bases; the
strongest of them, averaged with its near-duplicates, seeds the marking fit. When that first fit
is short, up to ``rival_fits`` further lines of the same band are fitted too, and one with more
than 1.5 times its support replaces it (a tyre mark or painted sign found first loses to the
boundary that outlasts it). When the two sides' fits are not a lane width apart on the ground,
the pair of the bands' fits and rivals that is (best supported) is taken before one side is
dropped (a puddle edge found first loses to the boundary beside it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from lanefollow.config import LaneConfig
from lanefollow.geometry import lane_width_ratio
from lanefollow.lines import (
    Candidates,
    Segment,
    border_candidates,
    clip_lines,
    fractions_in_half,
    hough_candidates,
    segment_x_at,
)
from lanefollow.preprocess import Prepared, Preprocessor
from lanefollow.ridge import MAX_PROFILES, MarkingFit, fit_marking

MIN_IMAGE_SIDE = 16
BORDER_LINES = 24  # border-piece search: Hough lines kept ...
BORDER_FITS = 8    # ... and marking fits tried (distinct lines; flat texture lines come first)
BORDER_PX = 6.0    # a border piece's end lies this close to the side border (the last profiles
#                    reaching past the border are incomplete)
FOLLOW_BORDER_PX = 16.0  # prior_first: a followed fit whose near end is this close to the image
#                          border is complete (a marking's centre stops about a line width,
#                          ~15 px near the kart at 848x480, short of the border it leaves by)


@dataclass(frozen=True)
class LaneBoundaries:
    """The ego lane's left and right boundary (``[x1, y1, x2, y2]``, bottom point first) or None."""

    left: Segment | None
    right: Segment | None
    confidence: float = 0.0
    reason: str = ""

    @property
    def count(self) -> int:
        return int(self.left is not None) + int(self.right is not None)

    def to_json(self) -> dict[str, list[float] | None]:
        def r(s: Segment | None) -> list[float] | None:
            return None if s is None else [round(float(v), 2) for v in s]

        return {"left": r(self.left), "right": r(self.right)}


def side_of(cands: Candidates, width: int, cfg: LaneConfig) -> np.ndarray:
    """+1 for left-boundary candidates, -1 for right: the slope sign, or for lines within
    ``vertical_band_deg`` of the vertical (either sign possible), the half they cross the ROI's
    bottom row in."""
    sign = np.where(cands.angle > 0, 1, -1)
    near_vertical = np.abs(cands.angle) < math.radians(cfg.vertical_band_deg)
    by_position = np.where(cands.x_ref < (width - 1) / 2.0, 1, -1)
    return np.where(near_vertical, by_position, sign)


def _band(narrow: tuple[float, float], widest: tuple[float, float], k: int, steps: int,
          ) -> tuple[float, float]:
    f = k / steps
    return (narrow[0] + f * (widest[0] - narrow[0]), narrow[1] + f * (widest[1] - narrow[1]))


def inwardness(cands: Candidates, width: int, side: int) -> np.ndarray:
    """Where a line meets the ROI's bottom row, as a fraction of the width measured from its own
    image border (0) towards the centre (0.5); negative outside the image."""
    x = cands.x_ref / width
    return x if side > 0 else (width - 1 - cands.x_ref) / width


@dataclass(frozen=True)
class SideResult:
    fit: MarkingFit | None
    reason: str
    widened: bool = False  # found only after widening the narrow threshold bands
    rivals: tuple[MarkingFit, ...] = ()  # the band's other marking fits (for the width check)
    prior_first: bool = False  # taken from the previous frame's line without the search


class LaneDetector:
    """Detects the ego lane's boundaries in single images; never raises on bad images.

    ``prior_first`` (the controller's choice, see :mod:`lanefollow.pipeline`): on a side with a
    prior line (the previous frame's boundary), that line is fitted first, and a fit as long as
    a fit gets (``1.5 x support >= MAX_PROFILES``, the rule that also ends the band search) that
    passes the slope, angle and vanishing-point tests is taken without the candidate search;
    otherwise the search runs as without it. This bounds a frame's work to one marking fit per
    side while a boundary is followed (the search tries up to ``max_fits`` lines per side). When
    the two sides' fits are then not a lane width apart, those sides are searched again."""

    def __init__(self, cfg: LaneConfig, prior_first: bool = False) -> None:
        self.cfg = cfg
        self.prior_first = prior_first
        self.pre = Preprocessor(cfg)
        # a line seen in the previous frame needs less support to be accepted again (shrinking
        # pieces of a boundary leaving the view in a bend)
        self.cfg_prior = replace(cfg, ridge_min_support=0.5 * cfg.ridge_min_support,
                                 min_length=0.5 * cfg.min_length)
        # a short piece at the image border (see _border_piece) is kept only as far as it is
        # straight within a tighter tolerance: its direction is all it gives
        self.cfg_border = replace(cfg, straight_tol_px=cfg.border_straight_tol
                                  * cfg.straight_tol_px)
        self.adaptive = None
        if cfg.auto:  # preset "auto": lanefollow.adaptive resolves the settings per run
            from lanefollow.adaptive import AdaptiveDetector

            self.adaptive = AdaptiveDetector(cfg, prior_first=prior_first)

    def detect(self, image: np.ndarray | None, prior: LaneBoundaries | None = None,
               ) -> LaneBoundaries:
        """Boundaries of ``image``. ``prior`` (the previous frame's boundaries, for image
        sequences) is tried on a side where the search finds nothing."""
        if self.adaptive is not None:
            return self.adaptive.detect(image, prior)  # type: ignore[return-value]
        bad = check_image(image)
        if bad:
            return LaneBoundaries(None, None, 0.0, bad)
        assert image is not None
        prep = self.pre.run(image)
        return self.detect_prepared(prep, prior)

    def detect_prepared(self, prep: Prepared, prior: LaneBoundaries | None = None,
                        ) -> LaneBoundaries:
        cfg = self.cfg
        width, height = prep.image_size
        hough: list[tuple[Candidates, np.ndarray]] = []

        def lines() -> tuple[Candidates, np.ndarray]:
            """The Hough candidates and their sides (computed once, and only when a side is
            searched)."""
            if not hough:
                cands = hough_candidates(prep, cfg)
                hough.append((cands, side_of(cands, width, cfg) if len(cands)
                              else np.zeros(0, int)))
            return hough[0]

        results: dict[str, SideResult] = {}
        followed: dict[str, SideResult | None] = {}
        for side, name in ((1, "left"), (-1, "right")):
            seg = None if prior is None else (prior.left if side > 0 else prior.right)
            if self.prior_first and seg is not None:
                fol = followed[name] = self._from_prior(prep, seg, name)
                if fol is not None and self._complete(prep, fol.fit, side, name):
                    results[name] = SideResult(fol.fit, "followed the previous frame's line, "
                                                        f"marking fit on {fol.fit.support} "
                                                        "profiles", prior_first=True)
                    continue
            results[name] = self._search(prep, lines, side, name, seg, followed)
        left, right = results["left"].fit, results["right"].fit
        if (left is not None and right is not None and cfg.width_tolerance > 0
                and (results["left"].prior_first or results["right"].prior_first)):
            ratio = lane_width_ratio(left.segment, right.segment, cfg, width, height)
            if ratio is not None and abs(ratio - 1.0) > cfg.width_tolerance:
                # not a lane width apart: the followed line may have drifted onto something
                # else; the sides it gave are searched as without prior_first
                for side, name in ((1, "left"), (-1, "right")):
                    if results[name].prior_first:
                        seg = prior.left if side > 0 else prior.right  # type: ignore[union-attr]
                        results[name] = self._search(prep, lines, side, name, seg, followed,
                                                     confirm=False)
                left, right = results["left"].fit, results["right"].fit
        if left is not None and right is not None:
            y = prep.y0 + prep.marks.shape[0] - 1.0
            if segment_x_at(left.segment, y) >= segment_x_at(right.segment, y) - 2.0:
                # both fits ended on the same marking (or crossed): keep the better supported
                if left.support >= right.support:
                    right, results["right"] = None, SideResult(None, "same marking as left")
                else:
                    left, results["left"] = None, SideResult(None, "same marking as right")
        if left is not None and right is not None and cfg.width_tolerance > 0:
            ratio = lane_width_ratio(left.segment, right.segment, cfg, width, height)
            if ratio is not None and abs(ratio - 1.0) > cfg.width_tolerance:
                # a rival fit of either band that is a lane width from the other side's fit
                # (a puddle edge or a painted sign found first loses to the boundary)
                pair = self._width_pair(results["left"], results["right"], width, height)
                if pair is not None:
                    for name, new, old in (("left", pair[0], left), ("right", pair[1], right)):
                        if new is not old:
                            results[name] = SideResult(new, f"rival fit on {new.support} "
                                                            "profiles, a lane width from the "
                                                            "other side")
                    left, right = pair
                    ratio = None
            if ratio is not None and abs(ratio - 1.0) > cfg.width_tolerance:
                # not a lane width apart on the ground: one of them is something else (a puddle
                # edge, a painted arrow, tyre marks); keep the better supported one
                why = SideResult(None, f"dropped: {ratio:.2f} lane widths from the other side")
                if left.support >= right.support:
                    right, results["right"] = None, why
                else:
                    left, results["left"] = None, why
        roi_h = prep.marks.shape[0]
        conf = [min(1.0, f.support / (0.5 * roi_h)) for f in (left, right) if f is not None]
        confidence = float(np.mean(conf)) * len(conf) / 2.0 if conf else 0.0
        reason = f"left: {results['left'].reason}; right: {results['right'].reason}"
        return LaneBoundaries(None if left is None else left.segment,
                              None if right is None else right.segment, confidence, reason)

    def _complete(self, prep: Prepared, fit: MarkingFit | None, side: int, name: str) -> bool:
        """A followed fit that the candidate search could not better: as long as a fit gets
        (the rule that ends the band search) or reaching the image's bottom row or this side's
        border at its near end (a boundary leaving the view; a rival outlasting it would have
        to be longer than the visible marking), with the search's own minimum support, and
        passing the slope, angle and vanishing-point tests the search applies."""
        if fit is None:
            return False
        width, height = prep.image_size
        roi_h = prep.marks.shape[0]
        if fit.support < max(5, int(self.cfg.ridge_min_support * roi_h)):
            return False
        x1, y1 = fit.segment[0], fit.segment[1]
        border = 0.0 if side > 0 else width - 1.0
        reaches = (y1 >= prep.y0 + roi_h - 1.0 - FOLLOW_BORDER_PX
                   or abs(x1 - border) <= FOLLOW_BORDER_PX)
        if not (1.5 * fit.support >= MAX_PROFILES or reaches):
            return False
        return self._plausible(fit.segment, width, height, name)

    def _search(self, prep: Prepared, lines: Callable[[], tuple[Candidates, np.ndarray]],
                side: int, name: str, seg: Segment | None,
                followed: dict[str, SideResult | None], confirm: bool = True) -> SideResult:
        """One side without prior_first: the candidate search, then the previous frame's line
        (``followed[name]`` when already fitted), then the border-piece search. ``confirm``:
        the followed fit (too short to be taken alone) may shorten the rival search (see
        :meth:`_side`); not when it is searched again because the width check failed."""
        cands, sides = lines()
        fol = followed.get(name) if confirm else None
        res = self._side(prep, cands.take(np.flatnonzero(sides == side)), side,
                         confirm=None if fol is None or fol.fit is None else fol.fit.segment)
        if (res.fit is None or res.widened) and seg is not None:
            # nothing in the narrow bands: the line followed from the previous frame is the
            # better guess than a line found only with widened thresholds
            fol = followed[name] if name in followed else self._from_prior(prep, seg, name)
            res = fol or res
        if res.fit is None:
            res = self._border_piece(prep, side, name) or res
        return res

    def _side(self, prep: Prepared, cands: Candidates, side: int,
              confirm: Segment | None = None) -> SideResult:
        """The band search of one side. ``confirm`` (prior_first: this frame's fit along the
        previous frame's line, too short to be taken alone): when the first fit found lies on
        that same marking, only ``PRIOR_RIVALS`` rivals are fitted instead of ``rival_fits``
        (the line it continues has already outlasted its rivals in earlier frames)."""
        cfg = self.cfg
        width, _ = prep.image_size
        name = "left" if side > 0 else "right"
        if len(cands) == 0:
            return SideResult(None, "no line with this slope sign")
        roi_box = (0.0, float(prep.y0), width - 1.0, prep.y0 + prep.marks.shape[0] - 1.0)
        segs, valid = clip_lines(cands.angle, cands.x_ref, cands.y_ref, roi_box)
        frac = np.where(valid, fractions_in_half(segs, width, name), 0.0)
        cands = cands.take(np.flatnonzero(frac >= cfg.side_fraction - 1e-9))
        if len(cands) == 0:
            return SideResult(None, "positional filter removed all")
        height = prep.image_size[1]
        x_h = cands.x_at(cfg.horizon * (height - 1)) / width
        cands = cands.take(np.flatnonzero((x_h >= cfg.vp_band[0]) & (x_h <= cfg.vp_band[1])))
        if len(cands) == 0:
            return SideResult(None, "vanishing-point prior removed all")
        ang = np.degrees(np.abs(cands.angle))
        inward = inwardness(cands, width, side)
        order = np.argsort(-cands.weight, kind="stable")
        tried = np.zeros(len(cands), bool)
        fits = 0
        steps = cfg.refine_steps
        # iterative threshold refinement: slope band first, then the intercept band, each from
        # narrow to the widest in `steps` steps; a band is widened only when no line in it
        # carries a marking
        for k in range(steps + 1):
            lo, hi = _band(cfg.angle_narrow, cfg.angle_max, k, steps)
            in_angle = (ang >= lo) & (ang <= hi)
            for j in range(steps + 1):
                ilo, ihi = _band(cfg.intercept_narrow, cfg.intercept_max, j, steps)
                sel = in_angle & (inward >= ilo) & (inward <= ihi) & ~tried
                if not sel.any():
                    continue
                idx = order[sel[order]]
                fits_after = 0
                if cfg.cluster_inner and idx.size > 1:
                    inner = inward[idx] >= inward[idx].mean() - 1e-9
                    idx = np.concatenate([idx[inner], idx[~inner]])
                found: list[tuple[MarkingFit, int]] = []
                rivals = cfg.rival_fits
                for i in idx:
                    if tried[i]:
                        continue
                    if found and (len(found) + fits_after >= 1 + rivals
                                  or 1.5 * found[0][0].support >= MAX_PROFILES):
                        # enough rivals tried, or the first fit is as long as a fit gets
                        break
                    near = self._near(cands, int(i), width, prep.marks.shape[0]) & sel
                    tried |= near
                    w = cands.weight[near]
                    angle = float(np.average(cands.angle[near], weights=w))
                    x_ref = float(np.average(cands.x_ref[near], weights=w))
                    fit = fit_marking(prep, angle, x_ref, cands.y_ref, cfg, side=side)
                    if fit is not None and not self._plausible(fit.segment, width, height, name):
                        fit = None
                    if (fit is not None and k + j > 0
                            and fit.contrast < cfg.widened_paint * prep.paint):
                        # found only with widened bands and dull: a tyre mark, shadow or
                        # puddle edge rather than paint
                        fit = None
                    if fit is not None:
                        if (not found and confirm is not None
                                and _same_marking(fit.segment, confirm, width)):
                            rivals = min(rivals, PRIOR_RIVALS)
                        found.append((fit, int(near.sum())))
                        continue
                    if found:
                        fits_after += 1
                        continue
                    fits += 1
                    if fits >= cfg.max_fits:
                        return SideResult(None, f"no marking along {fits} candidate lines")
                if found:
                    # the first marking found may be a short piece of something else (a tyre
                    # mark, a painted sign) that the ego boundary outlasts: a later line of
                    # the band replaces it only with clearly more support
                    fit, n = found[0]
                    rival, rn = max(found[1:], key=lambda f: f[0].support, default=(fit, n))
                    if rival.support > 1.5 * fit.support:
                        fit, n = rival, rn
                    more = f" (best of {len(found)})" if len(found) > 1 else ""
                    return SideResult(fit, f"{n} lines merged (slope band {k}, intercept band "
                                           f"{j}), marking fit on {fit.support} profiles"
                                           f"{more}", k + j > 0,
                                      tuple(f for f, _ in found if f is not fit))
        if fits == 0:
            return SideResult(None, "slope/intercept thresholds removed all")
        return SideResult(None, f"no marking along {fits} candidate lines")

    def _width_pair(self, lres: SideResult, rres: SideResult, width: int, height: int,
                    ) -> tuple[MarkingFit, MarkingFit] | None:
        """The best supported (left, right) pair among the bands' fits and rivals that is a
        lane width apart, or None."""
        best: tuple[int, MarkingFit, MarkingFit] | None = None
        for lf in (lres.fit, *lres.rivals):
            for rf in (rres.fit, *rres.rivals):
                if lf is None or rf is None or (lf is lres.fit and rf is rres.fit):
                    continue
                ratio = lane_width_ratio(lf.segment, rf.segment, self.cfg, width, height)
                if ratio is None or abs(ratio - 1.0) > self.cfg.width_tolerance:
                    continue
                y = max(lf.segment[1], rf.segment[1])
                if segment_x_at(lf.segment, y) >= segment_x_at(rf.segment, y) - 2.0:
                    continue
                if best is None or lf.support + rf.support > best[0]:
                    best = (lf.support + rf.support, lf, rf)
        return None if best is None else (best[1], best[2])

    def _from_prior(self, prep: Prepared, seg: Segment, name: str) -> SideResult | None:
        x1, y1, x2, y2 = seg
        if y1 - y2 < 1e-6:
            return None
        angle = math.atan2(x2 - x1, y1 - y2)
        y_ref = prep.y0 + prep.marks.shape[0] - 1.0
        x_ref = x1 - (y_ref - y1) * math.tan(angle)
        fit = fit_marking(prep, angle, x_ref, y_ref, self.cfg_prior,
                          side=1 if name == "left" else -1, refit_px=FOLLOW_REFIT_PX)
        width, height = prep.image_size
        # the vanishing-point prior is not applied: a line followed from the previous frame may
        # be the far piece of a bend, whose tangent misses the vanishing point
        if fit is None or not self._plausible(fit.segment, width, height, name, vp=False):
            return None
        x1, y1, x2, y2 = fit.segment
        if math.hypot(x2 - x1, y2 - y1) < self.cfg.prior_min_length * height:
            # the last sliver of a boundary leaving the view at an image corner spans too few
            # rows to give a direction (see LaneConfig.prior_min_length)
            return None
        return SideResult(fit, f"found along the previous frame's line, marking fit on "
                               f"{fit.support} profiles")

    def _border_piece(self, prep: Prepared, side: int, name: str) -> SideResult | None:
        """A short boundary piece leaving the image at this side's edge (the far part of a bend
        whose near part is out of view), searched for in the outer ``border_extent`` of the
        width when the whole-ROI search found nothing. Its end must lie on the side border, it
        must be at least ``border_min_length`` of the image height long (shorter slivers give
        no direction) and paint-bright (``step_paint`` of the frame's paint level: shadow,
        puddle and tyre-mark edges are dull), and it must pass the slope-sign and angle tests
        (not the vanishing-point one: a bend's far tangent misses it)."""
        cfg = self.cfg
        if cfg.border_extent <= 0 or cfg.hough != "standard":
            return None
        width, height = prep.image_size
        cands = border_candidates(prep, cfg, side, cfg.border_extent, cfg.border_votes,
                                  BORDER_LINES)
        tried = np.zeros(len(cands), bool)
        fits = 0
        for i in range(len(cands)):
            if fits >= BORDER_FITS:
                break
            if tried[i]:
                continue
            tried |= self._near(cands, i, width, prep.marks.shape[0])
            fits += 1
            fit = fit_marking(prep, float(cands.angle[i]), float(cands.x_ref[i]), cands.y_ref,
                              self.cfg_border, side=side)
            if fit is None:
                continue
            x1, y1, x2, y2 = fit.segment
            border = 0.0 if side > 0 else width - 1.0
            if (abs(x1 - border) > BORDER_PX or math.hypot(x2 - x1, y2 - y1)
                    < cfg.border_min_length * height
                    or fit.contrast < cfg.step_paint * prep.paint
                    or not self._plausible(fit.segment, width, height, name, vp=False)):
                continue
            return SideResult(fit, f"short piece at the {name} border, marking fit on "
                                   f"{fit.support} profiles")
        return None

    def _plausible(self, seg: Segment, width: int, height: int, name: str,
                   vp: bool = True) -> bool:
        """The fitted segment still passes the slope-sign, angle and vanishing-point tests."""
        cfg = self.cfg
        a = math.degrees(math.atan2(seg[2] - seg[0], seg[1] - seg[3]))
        if abs(a) >= cfg.vertical_band_deg and (a > 0) != (name == "left"):
            return False
        if not cfg.angle_max[0] - 1.0 <= abs(a) <= cfg.angle_max[1] + 1.0:
            return False
        if not vp:
            return True
        x_h = segment_x_at(seg, cfg.horizon * (height - 1)) / width
        return cfg.vp_band[0] <= x_h <= cfg.vp_band[1]

    def _near(self, cands: Candidates, i: int, width: int, roi_h: int) -> np.ndarray:
        """Candidates that are near-duplicates of line ``i`` (same marking)."""
        da = np.abs(cands.angle - cands.angle[i])
        # compare columns in the middle of the ROI, not at its bottom (far for flat lines)
        x_mid = cands.x_at(cands.y_ref - 0.25 * roi_h)
        dx = np.abs(x_mid - x_mid[i])
        return (da <= math.radians(3.0)) & (dx <= max(4.0, self.cfg.ridge_halfwidth * width))


SAME_MARKING = 0.005  # of the image width (4 px at 848): two fits on one marking differ by
#                      ~1-2 px; a tyre mark or the far edge of the paint lies a line width away
PRIOR_RIVALS = 1      # rival fits when the search's first fit continues the followed line
#                      (prior_first): rendered 10 fps recordings as sequences, F1 / precision /
#                      MAPD identical to 3 rivals (ccw-edge 0.9921, cw-zigzag 0.9922, circuit
#                      0.8883); 0 rivals lost a frame on ccw-edge (0.9901)


FOLLOW_REFIT_PX = 2.0  # a followed line's fit is not measured a second time when it lies
#                      within this of the previous frame's line (see ridge.fit_marking):
#                      rendered 10 fps recordings as sequences, F1 / precision identical at 2
#                      and 3 px, lost at 4 (circuit 0.8883 -> 0.8852); main-thread CPU per
#                      closed-loop tick p50 8.7 -> 7.3 ms over two simulated minutes


def _same_marking(a: Segment, b: Segment, width: int) -> bool:
    """Whether two boundary fits lie on one marking: within ``SAME_MARKING`` of the width at
    both ends of the rows they share."""
    lo, hi = max(min(a[1], a[3]), min(b[1], b[3])), min(max(a[1], a[3]), max(b[1], b[3]))
    if hi <= lo:
        return False
    tol = SAME_MARKING * width
    return all(abs(segment_x_at(a, y) - segment_x_at(b, y)) <= tol for y in (lo, hi))


def check_image(image: np.ndarray | None) -> str:
    """Empty string for a usable image, else why it is not (the frame gets no boundaries)."""
    if image is None:
        return "no image"
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3):
        return "not an image array"
    h, w = image.shape[:2]
    if h < MIN_IMAGE_SIDE or w < MIN_IMAGE_SIDE:
        return f"image too small ({w}x{h})"
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        return f"unsupported channel count {image.shape[2]}"
    if image.dtype != np.uint8 and not np.all(np.isfinite(image)):
        return "image has non-finite values"
    return ""

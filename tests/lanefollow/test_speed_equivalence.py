"""The controller's bounded-work detection (``LaneDetector(prior_first=True)``, the default of
``LanePipeline``) against the candidate search it shortcuts, on a rendered recording with ground
truth: the same detection figures with fewer marking fits per frame. The recording is rendered
deterministically, so the figures do not vary between runs; the bounds are the measured figures
with a small margin."""

from __future__ import annotations

import numpy as np
import pytest

import lanefollow.boundaries as boundaries
from lanefollow.boundaries import LaneBoundaries, LaneDetector
from lanefollow.config import load_config
from lanefollow.evaluate import evaluate, load_labels
from lanefollow.files import iter_items


def _run(rec, prior_first: bool, monkeypatch,
         ) -> tuple[dict, np.ndarray, list[str], np.ndarray]:
    calls = [0]
    fit = boundaries.fit_marking

    def counted(*a, **k):
        calls[0] += 1
        return fit(*a, **k)

    monkeypatch.setattr(boundaries, "fit_marking", counted)
    det = LaneDetector(load_config("kart"), prior_first=prior_first)
    items, _, _ = iter_items(rec, "centre")
    prev, dets, fits, reasons, had_prior = None, {}, [], [], []
    for it in items:
        calls[0] = 0
        had_prior.append(prev is not None)
        b = det.detect(it.image, prev)
        prev = b if b.count else None
        dets[it.key] = b.to_json()
        fits.append(calls[0])
        reasons.append(b.reason)
    monkeypatch.setattr(boundaries, "fit_marking", fit)
    return dets, np.asarray(fits), reasons, np.asarray(had_prior)


@pytest.mark.slow
def test_prior_first_keeps_the_figures_with_fewer_fits(eval_recordings, monkeypatch):
    """ccw-edge recording (254 frames, 10 fps, every bend): measured search F1 0.9921, MAPD
    0.681 px, marking fits per frame mean 2.94, p99 10; prior_first F1 0.9921, MAPD 0.707 px,
    mean 2.24, p99 6 (the closed loop's 30 fps frames: p99 2); 484 of the 508 sides followed."""
    rec = next(r for r in eval_recordings if "ccw-edge" in r.name)
    labels, _ = load_labels(rec / "groundtruth" / "lanes_centre.json")
    d0, f0, _, _ = _run(rec, False, monkeypatch)
    d1, f1, reasons, had_prior = _run(rec, True, monkeypatch)
    e0, e1 = evaluate(labels, d0), evaluate(labels, d1)
    print(f"search F1 {e0.images.f1:.4f} MAPD {e0.mapd_mean():.3f} fits mean {f0.mean():.2f} "
          f"p99 {np.percentile(f0, 99):.0f}; prior_first F1 {e1.images.f1:.4f} MAPD "
          f"{e1.mapd_mean():.3f} fits mean {f1.mean():.2f} p99 {np.percentile(f1, 99):.0f}")
    assert e1.images.f1 >= e0.images.f1 - 0.002
    assert e1.images.precision >= e0.images.precision - 0.002
    assert e1.mapd_mean() <= e0.mapd_mean() + 0.05          # measured +0.026 px
    assert f1.mean() <= 0.85 * f0.mean()                     # measured 0.76
    assert np.percentile(f1, 99) <= 0.7 * np.percentile(f0, 99)   # measured 0.6
    followed = sum(r.count("followed the previous frame's line") for r in reasons)
    print(f"sides followed: {followed} of {2 * len(reasons)}")
    assert followed >= 0.9 * 2 * len(reasons)                # measured 0.953
    # with a prior the frame's fits are at most the search's
    assert f1[had_prior].max() <= f0.max()


def test_a_prior_on_nothing_gives_the_search(eval_recordings):
    """A prior line along which no marking is found is not followed: the frame gets the
    search's result, whether or not prior_first is on (the prior is then only the search's
    fallback, as without prior_first)."""
    rec = next(r for r in eval_recordings if "ccw-edge" in r.name)
    items, _, _ = iter_items(rec, "centre")
    # vertical lines on the lane's surface near its centre; frames where a fit along either
    # of them still finds a marking (the fit's window is +-0.12 W wide near the kart) are skipped
    bogus = LaneBoundaries((414.0, 479.0, 414.0, 300.0), (434.0, 479.0, 434.0, 300.0))
    compared = 0
    for it in list(items)[::20]:
        on = LaneDetector(load_config("kart"), prior_first=True)
        prep = on.pre.run(it.image)
        if (on._from_prior(prep, bogus.left, "left") is not None
                or on._from_prior(prep, bogus.right, "right") is not None):
            continue
        a = on.detect(it.image, bogus)
        b = LaneDetector(load_config("kart"), prior_first=False).detect(it.image, bogus)
        assert a == b, (it.key, a.reason, b.reason)
        compared += 1
    assert compared >= 8, compared

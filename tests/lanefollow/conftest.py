"""Rendered kart recordings with ground truth for the lane tests (rendered once, then cached).

Two laps' worth of 848x480 centre-camera frames on the UTrack with the renderer's default
nuisances (hard shadows, sun glare, worn lines, tyre marks, exposure changes, noise, camera
vibration): one lap counter-clockwise with the kart alternating ~35 cm off-centre, one clockwise
on a zig-zag drive. Together > 500 frames, half of them in the bends. The harsh nuisance preset
(weak and very worn lines, motion blur, strong glare) is a stress set beyond the operating
domain. A lap of the ``circuit`` track (asphalt, kerbs) checks how the detector carries over to
a track it was not tuned on. The cache is the kartvo cache folder (``KARTVO_CACHE``); the
renderer resumes an interrupted render.
"""

from __future__ import annotations

from pathlib import Path

import pytest

EVAL_RECORDINGS = {
    "ccw-edge-default": dict(track="utrack", laps=1, seed=3, direction="ccw", profile="edge",
                             nuisances="default"),
    "cw-zigzag-default": dict(track="utrack", laps=1, seed=4, direction="cw", profile="zigzag",
                              nuisances="default"),
}
# a different track, never tuned on: asphalt, red/white kerbs in the bends, lanes 130-160 cm
# wide, bends both ways (radius down to ~3.5 m), an S-bend and a flat crossing; one full lap
CIRCUIT_RECORDINGS = {
    "circuit-zigzag-default": dict(track="circuit", laps=1, seed=5, direction="ccw",
                                   profile="zigzag", nuisances="default"),
}
# beyond the operating domain (reported, with a looser guard): very weak and worn lines,
# motion blur, strong vibration and glare
STRESS_RECORDINGS = {
    "cw-zigzag-harsh": dict(track="utrack", laps=1, seed=4, direction="cw", profile="zigzag",
                            nuisances="harsh"),
}


def render_eval_recording(name: str, cameras: tuple[str, ...] = ("centre",)) -> Path:
    from vo.demo import cache_dir
    from vo.sim.record import render_recording

    opts = dict({**EVAL_RECORDINGS, **CIRCUIT_RECORDINGS, **STRESS_RECORDINGS}[name])
    suffix = "" if cameras == ("centre",) else "-" + "-".join(cameras)
    out = cache_dir() / f"lanefollow-eval-{name}{suffix}"
    if not (out / "COMPLETE").exists():
        render_recording(out=out, cameras=cameras, progress=False, **opts)
    return out


@pytest.fixture(scope="session")
def eval_recordings() -> list[Path]:
    try:
        import vo.sim.record  # noqa: F401
    except ImportError as e:  # pragma: no cover - the renderer is part of the repo
        pytest.skip(f"the kart renderer is not available: {e}")
    return [render_eval_recording(n) for n in EVAL_RECORDINGS]


@pytest.fixture(scope="session")
def circuit_recording() -> Path:
    try:
        import vo.sim.record  # noqa: F401
    except ImportError as e:  # pragma: no cover - the renderer is part of the repo
        pytest.skip(f"the kart renderer is not available: {e}")
    return render_eval_recording("circuit-zigzag-default")


@pytest.fixture(scope="session")
def quick_recording() -> Path:
    """40 frames with all three cameras (the demo's quick recording)."""
    from vo.demo import ensure_recording

    return ensure_recording(quick=True)

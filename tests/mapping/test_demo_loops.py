"""Demo stage 30-loops on the quick sample recording: it reuses the odometry stage's VO run."""

from __future__ import annotations

import pytest

from tests.conftest import REPO


def test_loop_stage_reuses_the_odometry_stage_run(tmp_path, monkeypatch) -> None:
    import vo.odometry
    from mapping.demo_loops import stage as loops_stage
    from vo.demo import DemoContext
    from vo.demo_stage import stage as vo_stage

    rec = REPO / "datasets" / "kart_sample"          # 20 synthetic frames, no second lap
    if not (rec / "COMPLETE").exists():
        pytest.skip("datasets/kart_sample is absent")
    ctx = DemoContext(rec, tmp_path / "demo", quick=True)
    first = vo_stage(ctx)
    run = ctx.results["centre_vo"]

    def no_second_run(*a, **k):
        raise AssertionError("the loop stage ran the VO a second time")

    monkeypatch.setattr(vo.odometry, "run_vo", no_second_run)
    sec = loops_stage(ctx)
    assert ctx.results["centre_vo"] is run
    assert sec.metrics["frames"] == first.metrics["frames"] == 20
    assert sec.metrics["keyframes"] == first.metrics["keyframes"]
    assert (tmp_path / "demo" / "loops" / "loop_closed_tum.txt").exists()

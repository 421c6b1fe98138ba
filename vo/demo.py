"""``kartvo demo``: the main job. Renders (once, cached) a short two-lap kart recording with
ground truth, runs every registered demo stage on it and writes ``kartvo-demo/report.md``.

Stages are the ``kartvo.demo`` entry points, run in name order; each is a callable
``stage(ctx: DemoContext) -> DemoSection``. A stage that fails is reported in the report (and makes
the exit code non-zero) without hiding the others' results.
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from vo.cliutil import apply_common, make_parser
from vo.fileio import atomic_write_text

log = logging.getLogger(__name__)

DEMO_TRACK = "utrack"
DEMO_LAPS = 2
DEMO_SEED = 1


@dataclass
class DemoContext:
    recording: Path          # a kart recording written by `kartvo sim render` (vo.sources.kartlog)
    out: Path                # the report folder; stages put their figures here
    quick: bool = False      # fewer frames, for tests
    results: dict[str, Any] = field(default_factory=dict)  # one stage's result for later ones


@dataclass
class DemoSection:
    title: str
    markdown: str
    metrics: dict[str, float | int | str] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    ok: bool = True


def cache_dir() -> Path:
    """Where rendered recordings are cached: ``$KARTVO_CACHE`` or ``~/.cache/kartvo``, one
    sub-folder per renderer version so a change to the world never reuses stale renders."""
    from vo.sim.scene import SIM_VERSION

    base = os.environ.get("KARTVO_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "kartvo")
    return Path(base) / f"sim-v{SIM_VERSION}"


def ensure_recording(quick: bool = False) -> Path:
    """The demo recording, rendered into the cache folder the first time."""
    from vo.sim.record import render_recording  # the synthetic world (vo.sim)

    laps = 1 if quick else DEMO_LAPS
    rec = cache_dir() / f"demo-{DEMO_TRACK}-{laps}lap-seed{DEMO_SEED}"
    if not (rec / "COMPLETE").exists():
        log.info("rendering the demo recording into %s (once)", rec)
        render_recording(track=DEMO_TRACK, laps=laps, seed=DEMO_SEED, out=rec, quick=quick)
    return rec


def run_stages(ctx: DemoContext) -> list[DemoSection]:
    sections = []
    for ep in sorted(entry_points(group="kartvo.demo"), key=lambda e: e.name):
        t0 = time.perf_counter()
        try:
            sec = ep.load()(ctx)
        except Exception as e:  # a broken stage must not hide the others
            log.error("demo stage %s failed: %s", ep.name, e)
            sec = DemoSection(title=ep.name, ok=False,
                              markdown=f"**failed**: `{e}`\n\n```\n{traceback.format_exc()}```\n")
        sec.metrics.setdefault("stage seconds", round(time.perf_counter() - t0, 1))
        sections.append(sec)
    return sections


def write_report(ctx: DemoContext, sections: list[DemoSection]) -> Path:
    lines = ["# kartvo demo report", "",
             f"Recording: `{ctx.recording}` (synthetic track `{DEMO_TRACK}`, seed {DEMO_SEED})", "",
             "| stage | metric | value |", "|---|---|---|"]
    for s in sections:
        for k, v in s.metrics.items():
            lines.append(f"| {s.title} | {k} | {v} |")
    lines.append("")
    for s in sections:
        lines += [f"## {s.title}", "", s.markdown.strip(), ""]
        for f in s.figures:
            rel = os.path.relpath(f, ctx.out)
            lines += [f"![{Path(f).stem}]({rel})", ""]
    return atomic_write_text(ctx.out / "report.md", "\n".join(lines))


def main(argv: list[str]) -> int:
    p = make_parser("demo", "Render a short synthetic recording (cached) and run every "
                    "capability on it; writes kartvo-demo/report.md.")
    p.add_argument("-o", "--out", default="kartvo-demo", help="report folder (default kartvo-demo)")
    p.add_argument("--quick", action="store_true", help="one short lap (for smoke tests)")
    args = p.parse_args(argv)
    apply_common(args)
    from vo.fileio import check_output_dir

    check_output_dir(args.out, "-o")  # before the render and the stages, not after them
    t0 = time.perf_counter()
    ctx = DemoContext(recording=ensure_recording(args.quick), out=Path(args.out), quick=args.quick)
    ctx.out.mkdir(parents=True, exist_ok=True)
    sections = run_stages(ctx)
    report = write_report(ctx, sections)
    print(f"kartvo demo: {len(sections)} stages in {time.perf_counter() - t0:.0f} s -> {report}")
    for s in sections:
        status = "ok" if s.ok else "FAILED"
        summary = ", ".join(f"{k} {v}" for k, v in s.metrics.items() if k != "stage seconds")
        print(f"  [{status}] {s.title}: {summary}")
    return 0 if all(s.ok for s in sections) else 1

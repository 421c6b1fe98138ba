"""Runs every case of the bad-input corpus (corpus.py) in-process through ``vo.cli.main``.

Each case must give exit code 2 and exactly one line on stderr, starting ``kartvo: error:`` and
naming the offending file or option and the problem; no traceback; at most two warnings
logged on the way (no floods); within its timeout; and leave the files it was given
byte-for-byte unchanged, with nothing new written (no half outputs, no temp files).
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.badinput.builders import write
from tests.badinput.corpus import CASES, Case
from vo.cli import main

REPO = Path(__file__).resolve().parents[2]
MAX_WARNINGS = 2


def snapshot(root: Path) -> dict[str, str]:
    """Every path under ``root`` -> sha256 of its content ('dir' for folders, 'special' for
    pipes)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_dir():
            out[rel] = "dir"
        elif not p.is_file():          # a FIFO case: reading it would block
            out[rel] = "special"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _available(mod: str | None) -> bool:
    if mod is None:
        return True
    try:
        return importlib.util.find_spec(mod) is not None
    except ModuleNotFoundError:
        return False


def _params() -> list:
    out = []
    for c in CASES:
        marks = [pytest.mark.timeout(c.timeout)]
        if not _available(c.needs):
            marks.append(pytest.mark.skip(reason=f"{c.needs} does not exist yet"))
        if c.pending and not _available(c.pending):
            marks.append(pytest.mark.xfail(reason=f"passes once {c.pending} lands",
                                           strict=False))
        out.append(pytest.param(c, id=c.id, marks=marks))
    return out


def prepare(c: Case, root: Path) -> list[str]:
    for rel, content in c.files.items():
        write(root, rel, content)
    return [w.replace("{d}", str(root)) for w in shlex.split(c.argv)]


def check_error(c: Case, rc: int, stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert rc == c.rc, f"exit code {rc}, stderr: {stderr!r}"
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}: {stderr!r}"
    line = lines[0]
    assert line.startswith("kartvo: error:"), line
    for s in c.expect:
        assert s.lower() in line.lower(), f"{s!r} not in {line!r}"
    return line


@pytest.mark.parametrize("c", _params())
def test_case(c: Case, tmp_path: Path, capsys, caplog, monkeypatch) -> None:
    root = tmp_path / "case"
    root.mkdir()
    argv = prepare(c, root)
    monkeypatch.chdir(root)
    before = snapshot(root)
    capsys.readouterr()
    with caplog.at_level(logging.WARNING):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse and friends must not exit behind the dispatcher
            rc = e.code if isinstance(e.code, int) else 1
            pytest.fail(f"SystemExit({e.code}) escaped vo.cli.main; stderr: "
                        f"{capsys.readouterr().err!r}")
    err = capsys.readouterr().err
    if c.rc == 0:  # an input that must be accepted
        assert "Traceback" not in err and "kartvo: error" not in err, err
        assert rc == 0
        after = snapshot(root)
        given = {k: v for k, v in before.items() if k in c.files}
        changed = [k for k, v in given.items() if k not in c.replaces and after.get(k) != v]
        assert not changed, f"input files changed: {changed}"
        assert all(after.get(k) != before[k] for k in c.replaces), "the output was not rewritten"
        return
    check_error(c, rc, err)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) <= MAX_WARNINGS, warnings
    assert snapshot(root) == before, "files were changed or left behind"


def test_corpus_size_and_coverage() -> None:
    assert len([c for c in CASES if c.rc == 2]) >= 200
    commands = {shlex.split(c.argv)[0] for c in CASES}
    assert {"odometry", "compare", "eval", "calibrate", "sim", "lane", "demo"} <= commands
    lane = {shlex.split(c.argv)[1] for c in CASES if c.argv.startswith("lane ")}
    assert {"detect", "eval", "steer"} <= lane


# a handful end to end, through the installed `kartvo` entry point
E2E = ["traj-png-as-gt", "out-odometry-is-folder", "arg-odometry-ratio-text",
       "labels-missing-image-detect",
       # FFmpeg prints its own line for this unless told not to (vo.cli does)
       "video-text-lane-detect"]


@pytest.mark.parametrize("cid", E2E)
@pytest.mark.timeout(60)
def test_end_to_end(cid: str, tmp_path: Path) -> None:
    c = next(c for c in CASES if c.id == cid)
    root = tmp_path / "case"
    root.mkdir()
    argv = prepare(c, root)
    before = snapshot(root)
    kartvo = Path(sys.executable).with_name("kartvo")
    cmd = [str(kartvo)] if kartvo.exists() else [sys.executable, "-m", "vo.cli"]
    r = subprocess.run(cmd + argv, capture_output=True, text=True, timeout=50, cwd=root)
    line = check_error(c, r.returncode, r.stderr)
    assert line.startswith("kartvo: error:")
    assert r.stdout == ""
    assert snapshot(root) == before

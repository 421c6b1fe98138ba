"""Recording: the kart-log layout vo.sources reads, drops instead of blocking, kill -9 safety."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from lanefollow import LaneError
from lanefollow.controller import TickRecord
from lanefollow.record import Recorder, check_output_dir
from vo.camera import PinholeCamera
from vo.sources import open_source

REPO = Path(__file__).resolve().parents[2]
CAM = PinholeCamera(50.0, 50.0, 31.5, 23.5, 64, 48)


def _rec(i: int, t: float, reason: str = "both boundaries: theta1 19.0, theta2 16.5"
         ) -> TickRecord:
    return TickRecord(i, t, t, 0.01 * i, 0.3, 0.0, "engaged", "centre", reason, 12.5, 10.0,
                      True)


def _frames(i: int) -> dict[str, np.ndarray]:
    return {n: np.full((48, 64, 3), (i * 7 + k) % 256, np.uint8)
            for k, n in enumerate(("centre", "left", "right"))}


def test_recording_reads_back_with_vo_sources(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    r = Recorder(out, {n: CAM for n in ("centre", "left", "right")}, fps=30,
                 queue_size=16).start()
    for i in range(12):
        r.offer((_rec(i, i / 30, reason='commas, "quotes" and all'), _frames(i)))
    r.close()
    assert (out / "COMPLETE").exists() and r.dropped == 0 and r.written == 12
    for cam in ("centre", "left", "right"):
        src = open_source(out, cam=cam)
        frames = list(src)
        assert len(frames) == 12
        assert int(frames[5].image[0, 0, 0]) == (5 * 7 + ("centre", "left", "right").index(cam))
        assert src.controls["steer"][3] == pytest.approx(0.03)
        assert src.controls["timestamp"][11] == pytest.approx(11 / 30)
        assert src.camera.fx == 50.0
    import csv

    with (out / "decisions.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["reason"] == 'commas, "quotes" and all' and rows[0]["source"] == "centre"


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    r = Recorder(tmp_path / "rec", {"centre": CAM}, fps=30, queue_size=3)
    r.open()  # no writer thread: nothing drains the queue
    ok = [r.offer((_rec(i, i / 30), _frames(i))) for i in range(10)]
    assert ok == [True] * 3 + [False] * 7 and r.dropped == 7
    r.close()
    assert len(open_source(tmp_path / "rec")) == 3


def test_output_folder_checked_before_work(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(LaneError, match="not empty"):
        check_output_dir(tmp_path / "full")
    with pytest.raises(LaneError, match="parent folder"):
        check_output_dir(tmp_path / "no" / "such" / "rec")
    (tmp_path / "file").write_text("x")
    with pytest.raises(LaneError, match="not a folder"):
        check_output_dir(tmp_path / "file")


CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from lanefollow.controller import TickRecord
    from lanefollow.record import Recorder
    from vo.camera import PinholeCamera
    cam = PinholeCamera(50.0, 50.0, 31.5, 23.5, 64, 48)
    r = Recorder({out!r}, {{"centre": cam, "left": cam}}, fps=30).start()
    t0 = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - t0
        img = np.full((48, 64, 3), i % 256, np.uint8)
        ok = r.offer((TickRecord(i, t, t, 0.0, 0.3, 0.0, "engaged", "centre", "x", 1.0, 1.0,
                                 True), {{"centre": img, "left": img}}))
        if ok:  # what the recorder accepted is what a crash may lose
            print(i, f"{{t:.4f}}", flush=True)
        i += 1
        time.sleep(max(0.0, (i / 30) - (time.monotonic() - t0)))
""")


def test_kill_9_loses_at_most_one_second(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    p = subprocess.Popen([sys.executable, "-c", CHILD.format(repo=str(REPO), out=str(out))],
                         stdout=subprocess.PIPE, text=True)
    last_t = None
    try:
        t_start = time.monotonic()
        for line in p.stdout:
            idx, t = line.split()
            last_t = float(t)
            if last_t >= 2.5 or time.monotonic() - t_start > 60:
                break
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.kill()
        p.wait()
    assert last_t is not None and last_t >= 2.5
    assert not (out / "COMPLETE").exists()
    src = open_source(out, cam="centre")
    ts = src.controls["timestamp"]
    # every image that has a CSV row is whole and readable
    assert len(list(src)) == len(ts) > 0
    lost_s = last_t - float(ts[-1])
    print(f"kill -9: {lost_s:.3f} s of accepted ticks lost")
    # measured over 4 runs on the loaded 2-core machine: 0.06, 0.26, 0.35, 0.37 s (flush every
    # 0.5 s + up to 8 queued ticks); the bound is the "at most the last second"
    assert lost_s <= 1.0, f"lost {lost_s:.2f} s of recording"

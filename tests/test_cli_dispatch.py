"""The kartvo dispatcher: help, unknown commands, one-line errors."""

from __future__ import annotations

import subprocess
import sys

from vo.cli import _commands, main, run_guarded
from vo.errors import VOError


def test_help_lists_every_registered_command(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("odometry", "eval", "compare", "calibrate", "sim", "demo", "lane"):
        assert name in out
    assert set(_commands()) >= {"odometry", "eval", "demo", "lane"}


def test_unknown_command_is_one_line_error(capsys) -> None:
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kartvo: error: unknown command 'no-such-command'")


def test_user_error_becomes_one_line_and_exit_2(capsys) -> None:
    def boom(argv: list[str]) -> int:
        raise VOError("malformed calibration: fx missing", "cam.json")

    assert run_guarded(boom, []) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["kartvo: error: cam.json: malformed calibration: fx missing"]


def test_help_does_not_import_higher_layers() -> None:
    code = (
        "import sys; from vo.cli import main; main(['--help']);"
        "bad=[m for m in ('lanefollow','retrieval','mapping','cv2','gtsam','open3d') "
        "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr

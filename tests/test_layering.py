"""Data flows one way: vo <- retrieval <- mapping; lanefollow uses only vo."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# package -> packages it must never import
FORBIDDEN = {
    "vo": {"retrieval", "mapping", "lanefollow"},
    "retrieval": {"mapping", "lanefollow"},
    "mapping": {"lanefollow"},
    "lanefollow": {"retrieval", "mapping"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_imports(package: str) -> None:
    offenders = []
    for f in sorted((REPO / package).rglob("*.py")):
        bad = _imports(f) & FORBIDDEN[package]
        if bad:
            offenders.append(f"{f.relative_to(REPO)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def test_open3d_is_imported_lazily() -> None:
    """Open3D needs libusb; nothing may import it at module level."""
    offenders = []
    for f in sorted(REPO.glob("*/**/*.py")):
        if ".venv" in f.parts or "tests" in f.parts:
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in tree.body:
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            if any(m.split(".")[0] == "open3d" for m in mods):
                offenders.append(str(f.relative_to(REPO)))
    assert not offenders, offenders

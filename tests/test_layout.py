"""The package layout (docs/ARCHITECTURE.md, "Layout"): which subpackage may import which.

Read from the source with `ast`, so a lazy import inside a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fastslam"

# Each subpackage of fastslam and the subpackages it may import (itself always).
ALLOWED = {
    "core": set(),
    "sources": {"core"},
    "net": {"core"},
    "evaluation": {"core"},
    "ros2": {"core"},
    "apps": {"core", "sources", "net", "evaluation", "ros2"},
}
# The maths: no I/O, no network, no visualisation.
CORE_FORBIDDEN = {"zenoh", "rerun", "msgpack", "json", "os", "pathlib", "socket", "tqdm", "io"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            if node.module == "fastslam":
                names.update(f"fastslam.{alias.name}" for alias in node.names)
    return names


def _modules(sub: str) -> list[Path]:
    return sorted((PACKAGE / sub).glob("*.py"))


def test_every_module_lives_in_a_subpackage():
    loose = sorted(
        p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py", "__main__.py")
    )
    assert loose == []
    subs = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert subs == set(ALLOWED)


@pytest.mark.parametrize("sub", sorted(ALLOWED))
def test_imports_go_one_way(sub):
    bad = []
    for path in _modules(sub):
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] != "fastslam" or len(parts) < 2:
                continue
            target = parts[1]
            if target != sub and target not in ALLOWED[sub]:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert bad == []


def test_core_does_no_io_and_no_networking():
    bad = []
    for path in _modules("core"):
        for name in _imports(path):
            if name.split(".")[0] in CORE_FORBIDDEN:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert bad == []


def test_the_check_sees_a_forbidden_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    import zenoh\n    from fastslam.net import wire\n")
    assert {"zenoh", "fastslam.net"} <= _imports(probe)

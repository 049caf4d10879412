"""What may import what (docs/INTERNALS.md, "The map"): the layering holds in every source file.

Read from the sources' import statements (ast), so an import inside a function counts too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
OURS = {"runtime", "world", "agents", "coordinator", "engine", "launch", "recorder", "bridge", "bench"}
# package -> the packages of ours it may import (besides itself)
ALLOWED = {
    "runtime": set(),
    "world": {"runtime"},
    "agents": {"runtime"},
    "coordinator": {"runtime"},
    "recorder": {"runtime"},
    "engine": {"runtime", "world", "agents", "coordinator", "launch"},  # the three cores in one process
    "launch": {"runtime", "bridge", "engine"},  # engine: only for --engine local (launch/cli_run.py)
    "bridge": {"runtime", "launch", "recorder"},  # recorder: its reader of Rerun files, for the MCAP export
}


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.removeprefix("hysense.")) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.removeprefix("hysense.")))
    return out


def _sources(pkg: str) -> list[Path]:
    return sorted((REPO / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", sorted(ALLOWED))
def test_a_package_imports_only_what_its_layer_may(pkg: str) -> None:
    assert _sources(pkg), f"{pkg}/ has no sources"
    bad = [f"{p.relative_to(REPO)}:{line}: {mod}" for p in _sources(pkg) for line, mod in _imports(p)
           if mod.split(".")[0] in OURS - {pkg} - ALLOWED[pkg]]
    assert not bad, "\n".join(bad)


def test_only_the_recorder_imports_rerun() -> None:
    bad = [f"{p.relative_to(REPO)}:{line}: {mod}" for pkg in sorted(OURS - {"recorder"}) for p in _sources(pkg)
           for line, mod in _imports(p) if mod.split(".")[0] == "rerun"]
    assert not bad, "\n".join(bad)

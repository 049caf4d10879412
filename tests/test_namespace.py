"""hysense takes no top-level import name a robotics user's environment may already have: its packages
are imported as ``hysense.runtime``, ``hysense.launch``, …, so a user's own ``launch`` (ROS 2's launch
system has that name) ahead on the path changes nothing, and hysense's environment offers no
``launch``, ``runtime``, ``world`` or ``bench`` to another program."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests import launchkit as lk

NAMES = ("runtime", "world", "agents", "coordinator", "engine", "launch", "bench", "bridge", "recorder")


def _stand_ins(root: Path) -> Path:
    """A package of each of hysense's folder names that fails loudly when imported."""
    for name in NAMES:
        (root / name).mkdir(parents=True)
        (root / name / "__init__.py").write_text(f"raise ImportError('the stand-in {name} was imported')\n")
    return root


def test_another_program_finds_none_of_the_folder_names(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = ("import importlib.util, sys\n"
            f"found = [n for n in {NAMES!r} if importlib.util.find_spec(n) is not None]\n"
            "import hysense.launch.cli\n"
            "print(','.join(found) or 'none')\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "none"


def test_no_source_imports_a_folder_name_bare() -> None:
    """Every import of ours is spelled hysense.X (read from the sources with ast)."""
    bad = []
    for pkg in NAMES + ("tests",):
        for path in sorted((lk.REPO / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else []
                bad += [f"{path.relative_to(lk.REPO)}:{node.lineno}: {n}" for n in names if n.split(".")[0] in NAMES]
    assert not bad, "\n".join(bad)


@pytest.mark.e2e
def test_stand_in_packages_ahead_on_the_path_change_nothing(tmp_path: Path) -> None:
    """A mission started from another directory with a stand-in of every folder name first on
    PYTHONPATH (each raises ImportError when imported) runs as usual: no process of it imports one."""
    shadow = _stand_ins(tmp_path / "shadow")
    env = {**os.environ, "PYTHONPATH": str(shadow)}
    run_id = lk.unique_run_id("shadowed")
    out = tmp_path / run_id
    argv = [sys.executable, "-m", "hysense.launch", "run", lk.PAPER, "--robots", "2", "--seed", "3", "--no-record",
            "--set", "world.time_limit=3", "--set", "world.step_timeout=30", "--out", str(out), "--run-id", run_id,
            "--quiet"]
    proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    r = lk.finish(proc, out, run_id, 300.0)
    lk.assert_no_orphans(r)
    assert r.code in (0, 1), r  # a 3 s mission ends failed (not every target classified); nothing crashed
    assert r.result["ticks"] >= 30 and r.result["collisions"] == 0
    logs = "".join(p.read_text(errors="replace") for p in (out / "logs").glob("*.log"))
    assert "stand-in" not in logs and "stand-in" not in r.stderr

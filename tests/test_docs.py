"""The documentation stands on its own: no file under docs/, the README or any help text of ``hysense``
mentions an issue number, a commit id, a design or evaluation note the repository does not ship, or a
path outside the repository, and every repository path they name exists. BENCHMARKS.md is the
project's history (measurements with their dates and commits) and is exempt.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = sorted((REPO / "docs").glob("*.md")) + [REPO / "README.md"]
# rewritten on other branches; each leaves this set once that branch is merged
PENDING: set[str] = set()

FORBIDDEN = {
    "an issue number": re.compile(r"\bissues?\s*#?\d+|(?<![\w/&;])#\d+\b", re.IGNORECASE),
    "a commit id": re.compile(r"(?<![\w./-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}(?![\w-])"),
    "a note the repository does not ship": re.compile(r"\bDESIGN\b|\bEVALUATION\b|DESIGN\.md|EVALUATION\.md"),
    "a path outside the repository": re.compile(r"(?<![\w$])/(?:work|shared|home|Users)/"),
    "development history": re.compile(r"uncommitted|\bsession \d+|\bold name\b|\bformerly\b", re.IGNORECASE),
}
TOP = ("docs", "bench", "launch", "recorder", "runtime", "world", "agents", "coordinator", "bridge", "scenarios",
       "tests", "examples", ".ci")
# a repository path: a top-level folder, then a file name with an extension (``world/tick`` is a key)
REPO_PATH = re.compile(rf"(?<![\w./-])((?:{'|'.join(re.escape(t) for t in TOP)})/[\w./*{{}}-]*\.[a-z0-9]+)\b")
PLACEHOLDER = re.compile(r"[*{}<>]|\b(?:RUN|RUN_ID|DIR|HOST|NAME|FILE|ROLE|SCENARIO|OUT|PATH|ID|N|K)\b")


def offences(text: str) -> list[str]:
    out = []
    for what, pat in FORBIDDEN.items():
        for m in pat.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            out.append(f"line {line}: {what}: {m.group(0)!r}")
    return out


UP = re.compile(r"(?:\.\./)+[\w./-]*")


def outside(text: str, base: Path) -> list[str]:
    """Relative paths (``../X``) that, seen from ``base``, leave the repository or name nothing."""
    out = []
    for m in UP.finditer(text):
        target = (base / m.group(0)).resolve()
        if not target.is_relative_to(REPO) or not target.exists():
            out.append(f"line {text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}")
    return out


def missing_paths(text: str) -> list[str]:
    """Repository paths named in ``text`` (``docs/X.md``, ``bench/foo.py``, …) that do not exist; a
    path with a placeholder or a wildcard (``RUN``, ``{id}``, ``*``) counts if its folder exists."""
    out = []
    for m in REPO_PATH.finditer(text):
        p = m.group(1).rstrip(".")
        if PLACEHOLDER.search(p):
            p = p.split("/")[0]
        if not (REPO / p).exists():
            out.append(f"line {text.count(chr(10), 0, m.start()) + 1}: {p}")
    return out


@pytest.mark.parametrize("doc", [d for d in DOCS if d.name not in PENDING], ids=lambda d: d.name)
def test_docs_stand_on_their_own(doc: Path) -> None:
    text = doc.read_text()
    assert offences(text) + missing_paths(text) + outside(text, doc.parent) == [], doc.name


def _help_commands() -> list[list[str]]:
    cmds = [["--help"], ["--version"]]
    for sub in ("run", "node", "bench", "sweep", "report", "inspect", "render", "view", "screenshots", "fleet",
                "export"):
        cmds.append([sub, "--help"])
    for role in ("world", "coordinator", "agent", "router", "ros2"):
        cmds.append(["node", role, "--help"])
    return cmds


def test_help_texts_stand_on_their_own() -> None:
    bad = {}
    for args in _help_commands():
        r = subprocess.run([sys.executable, "-m", "hysense.launch", *args], capture_output=True, text=True, timeout=120,
                           cwd=REPO)
        assert r.returncode == 0, (args, r.stderr[-500:])
        text = r.stdout + r.stderr
        found = offences(text) + missing_paths(text) + outside(text, REPO)
        if "usage: python -m" in text:
            found.append("names its program as python -m …")
        if found:
            bad[" ".join(args)] = found
    assert bad == {}


def test_the_checks_catch_what_they_are_for() -> None:
    assert offences("see issue 17 and #12, fixed in 4e1f2a9c")  # issue numbers, a commit id
    assert offences("as DESIGN §3 says") and offences("in ../shared/EVALUATION.md")
    assert outside("see ../shared/DESIGN.md", REPO / "docs") and outside("../../x", REPO)
    assert not outside("[README](../README.md)", REPO / "docs")
    assert offences("from /work/shared/x") and offences("kept in uncommitted work")
    assert not offences("the paper's (16), row 3, 0.043, tcp/127.0.0.1:7447, 1600x1000, abc-1234567")
    assert missing_paths("see docs/NOPE.md") and not missing_paths("see docs/INTERNALS.md and runs/RUN/x")
    assert not missing_paths("the capture files bench/*.py and docs/{name}.md")

"""The README's commands work as written.

Every ``hysense`` command in the README's shell blocks parses with the real parser (so no option is
misspelt or gone), and every cheap one (``--help``, ``--version``, ``fleet … --check``, ``inspect`` of
a small run made here) exits 0 from the repository, with only the files git tracks (a fresh clone has
no others). The README's table of sweep conditions is the one ``launch.cli.condition_table`` makes
from ``launch.conditions.CONDITIONS``, so it cannot drift from what the sweep and ``--condition`` do.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hysense.launch.cli import RECORDER_COMMANDS, build_parser, condition_table
from tests import launchkit

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()
ENV = re.compile(r"^[A-Z_]+=\S+\s+")
PROMPT = re.compile(r"^\w+\$\s+")


def shell_commands(text: str) -> list[list[str]]:
    """The ``hysense`` commands of the ```sh blocks, split as the shell would (comments dropped,
    ``a && b`` as two commands, ``VAR=… `` prefixes and ``host$`` prompts removed)."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            for part in line.split("&&"):
                part = PROMPT.sub("", ENV.sub("", part.strip()))
                words = shlex.split(part, comments=True)
                if words[:1] == ["hysense"]:
                    out.append(words[1:])
    return out


COMMANDS = shell_commands(README)


def cheap(args: list[str]) -> bool:
    if args[:1] == ["inspect"]:  # of a run (an MCAP file is made by an export first)
        return not any(a.endswith(".mcap") for a in args)
    return bool({"--help", "--version", "--check"} & set(args))


def test_the_readme_has_commands_of_each_kind() -> None:
    kinds = {a[0] for a in COMMANDS}
    assert {"run", "view", "inspect", "sweep", "fleet", "report", "--version"} <= kinds, kinds
    assert sum(map(cheap, COMMANDS)) >= 5


@pytest.mark.parametrize("args", [a for a in COMMANDS if a[0] not in RECORDER_COMMANDS], ids=" ".join)
def test_each_launcher_command_parses(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    if cheap(args) and {"--help", "--version"} & set(args):
        return  # (argparse exits 0 on these; they are run below)
    build_parser().parse_args(args)


def test_view_commands_parse() -> None:
    from hysense.recorder.view import build_parser as view_parser

    for args in (a for a in COMMANDS if a[0] == "view" and "--help" not in a):
        view_parser().parse_args(args[1:])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("readme")
    r = launchkit.run([launchkit.PAPER, "--robots", "2", "--seed", "1", "--set", "world.time_limit=2",
                       "--set", "world.step_timeout=30"], tmp, "readme", timeout=300)
    assert (r.out / "run.rrd").exists(), r.stderr[-2000:]
    return r.out


def _tracked() -> set[str] | None:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        return None
    r = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True)
    return set(r.stdout.split()) if r.returncode == 0 else None


def test_every_cheap_command_exits_0(small_run: Path) -> None:
    tracked = _tracked()
    failed = {}
    for args in filter(cheap, COMMANDS):
        args = [str(small_run) if re.fullmatch(r"runs/RUN/?", a) else a for a in args]
        for a in args:  # a file the command reads is in the repository (a fresh clone has it)
            if tracked is not None and (REPO / a).is_file():
                assert a in tracked, f"{' '.join(args)}: {a} is not tracked by git"
        r = subprocess.run([sys.executable, "-m", "hysense.launch", *args], cwd=REPO, capture_output=True, text=True,
                           timeout=300)
        if r.returncode != 0:
            failed[" ".join(args)] = (r.returncode, r.stderr[-400:])
    assert failed == {}


def test_the_conditions_table_is_the_one_made_from_conditions() -> None:
    m = re.search(r"<!-- conditions table: made by launch.cli.condition_table -->\n(.*?)<!-- end of the conditions "
                  r"table -->", README, flags=re.S)
    assert m, "the README has the conditions table between its markers"
    assert m.group(1) == condition_table()


def test_every_condition_says_what_it_is() -> None:
    """A condition named after a policy says what the policy's summary says (the registry's, once); every
    other condition has a note of its own."""
    from hysense.launch.cli import CONDITION_NOTES
    from hysense.launch.conditions import CONDITIONS
    from hysense.runtime.policies import BUILTIN

    own = {p.name for p in BUILTIN if p.summary}
    assert set(CONDITION_NOTES) | (set(CONDITIONS) & own) == set(CONDITIONS)
    assert not set(CONDITION_NOTES) & own

"""The library API over the in-process engine (engine/api.py): the example of docs/LIBRARY.md runs
and gives the trajectory of ``hysense run --engine local`` with the same options; a tick at a time,
read between ticks; actions replace the agents' commands."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hysense.engine.api import Mission
from hysense.launch.cli import main as hysense

REPO = Path(__file__).resolve().parent.parent
PAPER = REPO / "scenarios" / "paper.toml"


def example() -> str:
    text = (REPO / "docs" / "LIBRARY.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1
    return blocks[0]


@pytest.mark.slow
def test_the_docs_example_runs_and_is_the_cli_local_run(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-c", example()], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("goal reached"), last
    code = hysense(["run", str(PAPER), "--seed", "0", "--robots", "3", "--policy", "greedy-nearest", "--engine",
                    "local", "--no-record", "--quiet", "--out", str(tmp_path / "run")])
    assert code == 0
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    assert result["engine"] == "local" and result["processes"] == []
    assert last.split()[-1] == result["trajectory_hash"][:12]  # the example printed the same trajectory
    assert f"W1 = {result['W1']} eta = {result['eta']}" in last


def test_a_tick_at_a_time_read_between_ticks(tmp_path: Path) -> None:
    with Mission.from_file(PAPER, seed=0, robots=3, out=tmp_path) as m:
        start = m.poses()
        assert m.k == 0 and not m.over and set(start) == {0, 1, 2}
        first = m.step()
        assert first.k == 0 and first.plan.k == 0 and [o.robot for o in first.observations] == [0, 1, 2]
        assert [c.k for c in first.commands] == [0, 0, 0] and [r.k for r in first.reports] == [0, 0, 0]
        assert m.k == 1
        prior = m.beliefs()
        assert set(prior) == {t.id for t in m.scenario.targets}  # the paper's targets are known
        assert m.run(max_ticks=20) == 20 and m.k == 21
        assert m.poses() != start  # the robots drive
        assert (tmp_path / "state" / "agent-0.msgpack").exists()  # the agents' logs, as a distributed run's
        s = m.score()
        assert s["classified"] >= s["confirmed"] + s["wrong"] - 0 and s["distance"] > 0
        m.run()
        assert m.over
        res = m.result()
        assert res["completed"] and res["done_k"] == m.engine.done.k and res["trajectory_hash"]
        with pytest.raises(RuntimeError):
            m.step()


def test_actions_replace_the_agents_commands(tmp_path: Path) -> None:
    with Mission.from_file(PAPER, seed=0, robots=3, out=tmp_path) as m:
        start = m.poses()
        for _ in range(30):
            m.step({0: (0.0, 0.0)})  # robot 0 held still; the others drive
        now = m.poses()
        assert now[0] == pytest.approx(start[0])
        assert now[1] != pytest.approx(start[1])
        # and a robot told to turn in place turns without moving off
        for _ in range(10):
            m.step({0: (0.0, 1.0)})
        turned = m.poses()[0]
        assert turned[:2] == pytest.approx(start[0][:2], abs=1e-6) and turned[2] != pytest.approx(start[0][2])

"""Faults that cannot silently miss (issue 19, item 2).

A bus pattern that touches no key of docs/PROTOCOL.md is refused before anything starts; a timed
fault whose time the mission never reached shows as not injected in result.json, in the summary line
and in the invariants.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hysense.runtime.keys import check_fault_pattern
from tests import launchkit as lk
from tests.helpers import Children, free_endpoint, run_id

# spec, a word the one-line refusal must contain
REFUSED = [
    ("garbage:hs/**:200", "prefix"),                       # absolute: relative to hs/{run}/ there is no hs/
    ("drop:hs/**/report:0.1", "prefix"),                   # the full key as docs/PROTOCOL.md writes it
    ("drop:robot/7/report:0.1", "robot 7 does not exist"),  # 3 robots: ids 0..2
    ("delay:coordinator/plan:20", "coordinator"),          # the role is coordinator, the key coord/plan
    ("duplicate:agent/*/report:0.5", "agent"),
    ("drop:robot/*/log:0.1", "matches no key"),            # a queryable: nothing is put on it
    ("drop:coord/plans:0.1", "matches no key"),
    ("kill:agent:5@3", "robot 5 does not exist"),          # timed faults name processes that must exist
    ("kill:planner@3", "ROLE one of"),
]


def test_patterns_that_touch_a_key_are_accepted_with_what_they_touch() -> None:
    assert check_fault_pattern("robot/*/report", 3) == ["robot/0/report", "robot/1/report", "robot/2/report"]
    assert check_fault_pattern("coord/plan", 3) == ["coord/plan"]
    assert "control" in check_fault_pattern("**", 2) and len(check_fault_pattern("**", 2)) == 3 * 2 + 7
    assert check_fault_pattern("**/cmd", 2) == ["robot/0/cmd", "robot/1/cmd"]
    for spec, needle in [x for x in REFUSED if not x[0].startswith("kill:")]:
        with pytest.raises(ValueError, match=needle):
            check_fault_pattern(spec.split(":")[1], 3)


def test_each_refused_spec_exits_2_with_one_line_and_starts_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from hysense.launch import cli
    from tests.helpers import forbid_processes

    started = forbid_processes(monkeypatch)
    for spec, needle in REFUSED:
        run = lk.unique_run_id("refused")
        out = tmp_path / run
        code = cli.main(["run", lk.PAPER, "--robots", "3", "--fault", spec, "--out", str(out), "--run-id", run,
                         "--quiet"])
        err = capsys.readouterr().err
        assert code == 2, (spec, err)
        lines = [x for x in err.strip().splitlines() if x]
        assert len(lines) == 1 and needle in lines[0] and spec in lines[0], (spec, err)
        assert "expected" in lines[0] or "write e.g." in lines[0], lines[0]
        assert not started and not out.exists(), f"{spec}: a refused run must start nothing"
    monkeypatch.undo()
    env = dict(os.environ, PYTHONPATH=str(lk.REPO))
    # the same spec in the scenario's [[faults]] is refused the same way
    scen = tmp_path / "faulty.toml"
    scen.write_text(Path(lk.PAPER).read_text() + '\n[[faults]]\nspec = "drop:hs/**/report:0.1"\n')
    p = subprocess.run([sys.executable, "-m", "hysense.launch", "run", str(scen), "--out", str(tmp_path / "s")],
                       cwd=lk.REPO, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "prefix" in p.stderr and not (tmp_path / "s").exists(), p.stderr


@pytest.mark.e2e
def test_a_timed_fault_the_mission_ended_before_shows_as_not_injected(tmp_path: Path) -> None:
    late = "kill:coordinator@800"  # the paper mission reaches its goal long before 800 s of sim time
    r = lk.run([lk.PAPER, "--robots", "2", "--seed", "1", "--no-record", "--fault", late,
                "--fault", "duplicate:robot/*/report:0.1"], tmp_path, "late")
    assert r.code == 3, r  # completed, but a fault it was asked for did not happen: not a pass
    assert r.result["sim_time"] < 800
    faults = {f["spec"]: f for f in r.result["faults"]}
    f = faults[late]
    assert f["injected"] is None and f["not_injected"] is True, f
    assert "before 800" in f["missed"], f
    assert not faults["duplicate:robot/*/report:0.1"].get("not_injected")  # a bus fault applies for the whole run
    assert r.result["invariants"]["faults_injected"] is False
    assert r.result["invariants"]["mission_completed"] is True
    summary = r.stdout.splitlines()[0]
    assert summary.startswith("completed") and f"faults NOT injected: {late}" in summary, r.stdout
    assert "invariants FAILED: faults_injected" in summary, r.stdout
    assert any(e["text"].startswith(f"fault NOT injected: {late}") for e in r.result["events"])


def test_a_node_started_by_hand_refuses_a_pattern_that_touches_nothing() -> None:
    with Children() as kids:
        p = kids.spawn(["-m", "hysense.world", "--run", run_id(), "--scenario", lk.PAPER, "--connect", free_endpoint(),
                        "--no-record", "--fault", "drop:hs/*/robot/*/report:0.1"])
        assert p.wait(30.0) == 2, kids.stderr(p)
        assert "prefix" in kids.stderr(p)

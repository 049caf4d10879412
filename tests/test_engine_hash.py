"""The in-process engine is the distributed lockstep's statement: ``hysense run --engine local``
and ``hysense run`` (every role a process, over Zenoh) of the same scenario, seed and options give
the same trajectory hash and the same figures, over policies, both stop rules, frontier
exploration, unknown targets and obstacles, 3 and 16 robots (a longer matrix: BENCHMARKS.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# (not beliefs' keys nor coverage: the distributed world may tick once past Done before it hears of it, and
# its coordinator merges that tick's reports' poses and detections, though no measurement of theirs)
SAME = ("trajectory_hash", "done_k", "ticks", "W1", "classified", "confirmed", "wrong", "score", "distance",
        "eta", "collisions", "measurements", "curve", "lost_measurements", "unreported_measurements")

# (scenario, condition, robots, seed): every policy family, both stop rules (measured/classified and
# budget), frontier exploration with unknown obstacles and targets, 3 and 16 robots
MATRIX = [
    ("paper.toml", "info-known", 3, 2),
    ("paper.toml", "greedy-nearest", 3, 1),
    ("paper.toml", "info-voi", 3, 3),
    ("paper.toml", "info-blind", 3, 0),
    ("budget.toml", "info-tau", 3, 0),
    ("paper.toml", "info-unknown", 16, 0),
]


def run(tmp: Path, scenario: str, condition: str, robots: int, seed: int, engine: str) -> dict:
    out = tmp / engine
    cmd = [sys.executable, "-m", "hysense.launch", "run", str(REPO / "scenarios" / scenario), "--condition", condition,
           "--robots", str(robots), "--seed", str(seed), "--engine", engine, "--no-record", "--quiet",
           "--set", "world.step_timeout=30", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO)
    assert r.returncode == 0, (engine, r.stdout[-1000:], r.stderr[-2000:])
    return json.loads((out / "result.json").read_text())


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "condition", "robots", "seed"), MATRIX,
                         ids=[f"{s[:-5]}-{c}-{n}r-s{k}" for s, c, n, k in MATRIX])
def test_local_and_distributed_lockstep_runs_are_the_same_run(tmp_path: Path, scenario: str, condition: str,
                                                            robots: int, seed: int) -> None:
    local = run(tmp_path, scenario, condition, robots, seed, "local")
    dist = run(tmp_path, scenario, condition, robots, seed, "distributed")
    assert (local["engine"], dist["engine"]) == ("local", "distributed")
    assert dist["held_ticks"] == 0  # (a held tick makes the distributed run another trajectory)
    assert {k: local[k] for k in SAME} == {k: dist[k] for k in SAME}
    assert local["beliefs"].items() <= dist["beliefs"].items()  # (same beliefs of every target local knows)


def test_the_local_engine_refuses_what_needs_processes(tmp_path: Path) -> None:
    paper = str(REPO / "scenarios" / "paper.toml")
    for extra, named in ((["--fault", "kill:agent:0@5"], "--fault"), (["--secure"], "--secure"),
                         (["--ros2"], "--ros2"), (["--realtime", "2"], "--realtime"),
                         (["--restart", "agent=on-failure"], "--restart"), (["--viewer"], "live viewer")):
        r = subprocess.run([sys.executable, "-m", "hysense.launch", "run", paper, "--engine", "local", "--out",
                            str(tmp_path / "x"), *extra], capture_output=True, text=True, timeout=120, cwd=REPO)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and named in lines[0] and "--engine local" in lines[0], r.stderr
        assert not (tmp_path / "x" / "result.json").exists()


@pytest.mark.slow
def test_a_local_run_records_every_role_as_a_distributed_run_does(tmp_path: Path) -> None:
    from hysense.runtime.recording import iter_records

    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hysense.launch", "run", str(REPO / "scenarios" / "paper.toml"),
                        "--robots",
                        "3", "--seed", "0", "--engine", "local", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["rrd"] and (out / "run.rrd").stat().st_size > 0
    assert result["recorder"]["errors"] == {} and result["recorder"]["refused"] == {}
    files = sorted(p.name for p in (out / "rrd").glob("*.hsrec"))
    assert files == ["agent-0-1.hsrec", "agent-1-1.hsrec", "agent-2-1.hsrec", "coordinator-0-1.hsrec",
                     "launch-0-1.hsrec", "world-0-1.hsrec"]
    kinds = {name: {type(x).__name__ for x in iter_records(out / "rrd" / name)} for name in files}
    assert {"WorldScene", "TruthScene", "WorldFrame", "Truth", "Event"} <= kinds["world-0-1.hsrec"]
    assert {"Assignments", "BeliefRow", "Progress"} <= kinds["coordinator-0-1.hsrec"]
    assert {"AgentPose", "TreeUpdate"} <= kinds["agent-0-1.hsrec"] and kinds["launch-0-1.hsrec"] == {"ScoreCurve"}
    frames = [x.k for x in iter_records(out / "rrd" / "world-0-1.hsrec") if type(x).__name__ == "WorldFrame"]
    assert frames == list(range(result["done_k"] + 1))  # every tick up to Done, once

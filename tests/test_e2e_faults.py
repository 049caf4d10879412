"""Faults injected into lockstep runs of the paper scenario: the mission survives and nothing is lost."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests import launchkit as lk

pytestmark = pytest.mark.e2e

INVARIANTS = ("mission_completed", "no_lost_measurements", "no_collisions", "no_orphan_process",
              "no_stale_command_applied", "beliefs_rebuilt_exactly")


def _check(r: lk.Run, spec: str) -> dict:
    assert r.code == 0, r
    res = r.result
    bad = {k: v for k, v in res["invariants"].items() if v is False}  # (None: does not apply, e.g. realtime)
    assert not bad, (bad, res["reason"], res.get("faults"))
    assert set(INVARIANTS) <= set(res["invariants"])
    faults = {f["spec"]: f for f in res["faults"]}
    assert spec in faults, res["faults"]
    return faults[spec]


@pytest.mark.parametrize("spec", ["kill:agent:1@5", "kill:coordinator@5", "kill:router@5", "stop:agent:1@5+2"])
def test_process_fault_is_detected_and_recovered(spec: str, tmp_path: Path) -> None:
    # a SIGSTOP lasts D seconds of wall time; in lockstep the two other robots may finish the mission
    # within them (in one run the launcher was already shutting down 5.5 s after its start), so that
    # case runs paced: at 2x, SIGCONT comes at about 9 s of sim time, and the mission needs 16 s or more
    pace = ["--realtime", "2"] if spec.startswith("stop:") else []
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "1", "--fault", spec, "--no-record", *pace], tmp_path, "fault")
    f = _check(r, spec)
    assert f["injected"] is not None and f["injected"] >= 5.0
    assert f["detected"] is not None and f["detected"] >= f["injected"], f
    assert f["recovered"] is not None, f
    procs = {(p["role"], p["id"]): p for p in r.result["processes"]}
    if spec.startswith("kill:agent"):
        assert procs[("agent", "1")]["exit_code"] == -9 and procs[("agent", "1")]["restarts"] == 0
        # the lost robot stopped where it was killed: the others did the mission
        assert r.result["classified"] >= r.result["goal"]
    elif spec.startswith("kill:coordinator"):
        assert procs[("coordinator", "0")]["restarts"] == 1
        assert len(procs[("coordinator", "0")]["pids"]) == 2
    elif spec.startswith("kill:router"):
        assert procs[("router", "0")]["restarts"] == 1
        # an outage is no death: every process waits through it, and the run is the seed's trajectory
        clean = lk.run([lk.PAPER, "--robots", "3", "--seed", "1", "--no-record"], tmp_path, "clean")
        assert clean.code == 0, clean
        assert r.result["trajectory_hash"] == clean.result["trajectory_hash"], r.result["events"]
    else:  # a SIGSTOPped agent is noticed by its lease (about 1 s) and comes back after SIGCONT
        assert 0.3 <= f["detect_latency_s"] <= 3.0, f
        assert procs[("agent", "1")]["exit_code"] == 0


def test_a_process_still_stopped_when_the_mission_ends_is_continued_and_exits_cleanly(tmp_path: Path) -> None:
    """SIGSTOP for 60 s in lockstep: the other robots finish long before; the launcher sends SIGCONT
    at the end, so the agent exits on the shutdown (code 0) instead of being killed after the grace."""
    spec = "stop:agent:1@3+60"
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "1", "--fault", spec, "--no-record"], tmp_path, "fault")
    assert r.code == 0, r
    f = {x["spec"]: x for x in r.result["faults"]}[spec]
    assert f["detected"] is not None  # (its token may come back during the shutdown: "recovered" then)
    assert any(e["text"].startswith("SIGCONT agent 1 (the mission ended") for e in r.result["events"])
    procs = {(p["role"], p["id"]): p for p in r.result["processes"]}
    assert procs[("agent", "1")]["exit_code"] == 0


@pytest.mark.parametrize("spec", ["drop:robot/*/report:0.05", "duplicate:robot/*/report:0.5",
                                  "delay:robot/*/cmd:30", "drop:coord/plan:0.05"])
def test_bus_fault_loses_nothing(spec: str, tmp_path: Path) -> None:
    # a lost message is asked of its sender (runtime/gaps.py) within a few round trips: the step
    # timeout is only the last resort, and a long one keeps a loaded machine from holding a tick
    # (a held tick is no longer the seed's trajectory: the invariant deterministic fails, exit 3)
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "2", "--fault", spec, "--no-record",
                "--set", "world.step_timeout=30"], tmp_path, "bus")
    _check(r, spec)
    assert r.result["lost_measurements"] == 0


def test_ten_thousand_bad_messages_change_nothing(tmp_path: Path) -> None:
    """A rogue floods every key the processes subscribe to; the run is the same as without it."""
    args = [lk.PAPER, "--robots", "3", "--seed", "5", "--no-record", "--set", "world.time_limit=120",
            "--set", "coordinator.goal=12"]
    clean = lk.run(args, tmp_path, "clean")
    assert clean.result["trajectory_hash"]
    spec = "garbage:**:3000"
    dirty = lk.run([*args, "--fault", spec], tmp_path, "dirty")
    log = (dirty.out / "logs" / "rogue-0.log").read_text()
    sent = int(re.search(r"sent (\d+) bad payloads", log).group(1))
    rejected = sum(dirty.result["rejected"].values())
    assert sent >= 10_000, f"the rogue sent only {sent}"
    assert rejected >= 10_000, dirty.result["rejected"]
    keys = set(dirty.result["rejected"])
    for part in ("/world/tick", "/cmd", "/obs", "/report", "/coord/plan", "/control"):
        assert any(part in k for k in keys), (part, sorted(keys))
    # no change of state: the same trajectories, measurements and beliefs as the clean run
    for key in ("trajectory_hash", "ticks", "measurements", "beliefs", "W1", "distance"):
        assert dirty.result[key] == clean.result[key], key
    assert all(p["exit_code"] == 0 for p in dirty.result["processes"] if p["role"] != "rogue")

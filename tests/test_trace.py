"""The tick timeline (runtime/trace.py, bench/timeline.py): events recorded only when asked, stretches
computed right, and a traced run is the same run."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.bench import timeline
from hysense.runtime import trace
from tests import launchkit as lk


def test_events_are_kept_and_written_only_when_enabled(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(trace, "_events", [])
    monkeypatch.setattr(trace, "ENABLED", False)
    monkeypatch.setenv(trace.ENV, str(tmp_path / "t"))
    trace.event("sense", 1)
    assert trace.dump("world", "0") is None and not (tmp_path / "t").exists()
    monkeypatch.setattr(trace, "ENABLED", True)
    trace.event("sense", 1)
    trace.event("sensed", 1)
    path = trace.dump("world", "0")
    assert path is not None and path.parent == tmp_path / "t" and path.name.startswith("world-0-")
    rows = [line.split() for line in path.read_text().splitlines()]
    assert [(n, k) for _, n, k in rows] == [("sense", "1"), ("sensed", "1")]
    assert int(rows[0][0]) <= int(rows[1][0])


def _write(d: Path, name: str, events: list[tuple[int, str, int]]) -> None:
    (d / f"{name}-4242.trace").write_text("".join(f"{t} {n} {k}\n" for t, n, k in events))


def test_stretches_of_a_known_timeline(tmp_path: Path) -> None:
    # 30 ticks of 10 ms: sensing 1 ms, publishing 0.5 ms, the agent's observation decoded 0.2 ms after
    # publishing ends and acted on 0.1 ms later, its command sent after 2 ms and in at the world 0.4 ms
    # later, the barrier 0.05 ms after that; the plan for k leaves the coordinator 0.3 ms after the reports
    us = 1000
    world, agent, coord = [], [], []
    for k in range(30):
        t0 = k * 10_000 * us
        world += [(t0, "sense", k), (t0 + 1000 * us, "sensed", k), (t0 + 1500 * us, "published", k),
                  (t0 + 4200 * us, "cmd/0", k), (t0 + 4250 * us, "cmds", k), (t0 + 4300 * us, "step", k)]
        agent += [(t0 + 1700 * us, "obs", k), (t0 + 1800 * us, "act", k), (t0 + 3800 * us, "cmd", k),
                  (t0 + 3900 * us, "report", k), (t0 + 5000 * us, "plan", k)]
        coord += [(t0 + 4500 * us, "reports", k), (t0 + 4800 * us, "plan", k)]
    _write(tmp_path, "world-0", world)
    _write(tmp_path, "agent-0", agent)
    _write(tmp_path, "coordinator-0", coord)
    s = timeline.summary(tmp_path)
    want = {"world: sense": 1000, "world: publish": 500, "world: wait for commands": 2750,
            "world: step (barrier to next sensing)": 5750, "tick": 10_000,
            "agent: obs transit (sensed to decoded)": 700, "agent: obs to act": 100,
            "agent: decide (act to command sent)": 2000, "agent: cmd transit (sent to world)": 400,
            "agent: plan lead (Plan k-1 before Observation k)": 6700,
            "coordinator: reports in to plan sent": 300}
    assert {name: v["p50_us"] for name, v in s.items()} == want
    assert s["tick"]["n"] == 30 - 3 - 5  # the first tenth and the last five ticks are left out


@pytest.mark.e2e
def test_a_traced_run_is_the_same_run_and_its_world_stretches_add_up(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    args = [lk.PAPER, "--robots", "3", "--seed", "4", "--no-record", "--set", "world.time_limit=8"]
    plain = lk.run(args, tmp_path, "plain")
    monkeypatch.setenv(trace.ENV, str(tmp_path / "trace"))
    traced = lk.run(args, tmp_path, "traced")
    assert plain.code == traced.code and traced.result["ticks"] > 40
    assert traced.result["trajectory_hash"] == plain.result["trajectory_hash"]
    files = sorted(p.name.rsplit("-", 1)[0] for p in (tmp_path / "trace").glob("*.trace"))
    assert {"world-0", "coordinator-0", "agent-0", "agent-1", "agent-2"} <= set(files)
    s = timeline.summary(tmp_path / "trace")
    # the world's four stretches partition its tick: their means add up to the tick's
    parts = ("world: sense", "world: publish", "world: wait for commands", "world: step (barrier to next sensing)")
    assert sum(s[p]["mean_us"] for p in parts) == pytest.approx(s["tick"]["mean_us"], abs=1.0)
    assert all(s[p]["p50_us"] > 0 for p in parts)
    assert s["agent: obs transit (sensed to decoded)"]["n"] == 3 * s["tick"]["n"]
    # a tick ends with the last command in: every agent's command reached the world before the barrier
    assert s["agent: cmd transit (sent to world)"]["p50_us"] < s["world: wait for commands"]["p50_us"]

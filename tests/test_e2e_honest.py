"""Runs that never overstate, and nothing lost when processes restart (whole missions).

- a lockstep run whose coordinator is asked for ``coord/state`` on every tick has the same trajectory
  hash as the run nobody asks: a query is a read, and the coordinator merges nothing for it;
- a small fault soak (bench/bench_soak.py): seeded random message faults, and kills with restarts;
  every run completes with 0 lost and 0 unreported measurements, message faults keep the fault-free
  hash, and the exit status is 0 only when every invariant holds.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

import pytest

from tests import launchkit as lk

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STEADY = ["--set", "world.step_timeout=30"]  # a loaded machine holds no tick (a held tick changes the hash)


def test_coord_state_queried_every_tick_keeps_the_trajectory_hash(tmp_path: Path) -> None:
    from hysense.launch.run import free_port
    from hysense.runtime import keys
    from hysense.runtime.bus import Bus, BusConfig
    from hysense.runtime.messages import CoordState, Tick

    args = [lk.PAPER, "--robots", "3", "--seed", "905", "--no-record", *STEADY]
    plain = lk.run(args, tmp_path, "plain")
    assert plain.code == 0, plain
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc, out, run_id = lk.start([*args, "--listen", ep], tmp_path, "asked")
    ticks: queue.SimpleQueue[int] = queue.SimpleQueue()
    answered: list[int] = []
    stop = threading.Event()
    bus = None
    try:
        deadline = time.monotonic() + 60
        while bus is None and time.monotonic() < deadline:
            try:
                bus = Bus(BusConfig(run_id, connect=[ep], connect_timeout_ms=1000), role="probe", node_id="0",
                          incarnation=1)
            except Exception:
                time.sleep(0.2)
        assert bus is not None, "could not connect to the run's router"
        bus.subscribe(keys.tick(run_id), Tick, lambda _k, t: ticks.put(t.k))

        def ask() -> None:  # (never from a handler: a query blocks)
            while not stop.is_set():
                try:
                    k = ticks.get(timeout=0.2)
                except queue.Empty:
                    continue
                if bus.query(keys.coord_state(run_id), CoordState, timeout=2.0):
                    answered.append(k)

        asker = threading.Thread(target=ask, daemon=True)
        asker.start()
        r = lk.finish(proc, out, run_id, timeout=300)
    finally:
        stop.set()
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            lk.kill_tree(proc, run_id)
    lk.assert_no_orphans(r)
    assert r.code == 0, r
    assert len(set(answered)) >= r.result["ticks"] // 2, (len(set(answered)), r.result["ticks"])
    assert r.result["held_ticks"] == 0 and r.result["invariants"]["deterministic"] is True
    assert r.result["trajectory_hash"] == plain.result["trajectory_hash"]


def test_a_small_fault_soak_loses_nothing(tmp_path: Path) -> None:
    """Three seeds of bench/bench_soak.py: message faults only (against its fault-free run), a
    coordinator kill and an agent kill, each with on-failure restarts."""
    from hysense.bench.bench_soak import one_run, schedule, verdict

    for seed in (910, 911, 912):  # messages, kill coordinator, kill agent (seed mod 5)
        kind, faults, restart = schedule(seed)
        row = {"seed": seed, "kind": kind, "run": one_run(seed, faults, restart, 3, tmp_path / f"s{seed}", 400.0)}
        if kind == "messages":
            row["baseline"] = one_run(seed, [], [], 3, tmp_path / f"s{seed}-clean", 400.0)
        assert not verdict(row), (seed, kind, faults, verdict(row), row["run"])
        assert row["run"]["lost"] == 0 and row["run"]["unreported"] == 0


def test_a_coordinator_restarted_while_an_agent_is_dead_fuses_what_that_agent_logged(tmp_path: Path) -> None:
    """The coordinator dies, then an agent that never comes back: the restarted coordinator cannot
    ask the agent, and reads its persisted log instead (it is on this host), so nothing the agent
    held is lost."""
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "900", "--no-record", *STEADY,
                "--fault", "kill:coordinator@7.1", "--fault", "kill:agent:1@8.5",
                "--restart", "coordinator=on-failure", "--restart", "agent=never"], tmp_path, "deadlog")
    assert r.result["completed"], r
    held_by_1 = [s for s in (r.result["lost_sample"] or [])]
    assert r.result["lost_measurements"] == 0, held_by_1
    # what agent 1 died holding unlogged went with it (gone_with_agents); nothing else is unaccounted for
    assert r.result["unreported_measurements"] == 0 and r.result["invariants"]["no_lost_measurements"], r.result
    assert r.code == 0, r

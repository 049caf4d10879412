"""bench/bench_floor.py: the lockstep protocol with the work taken out, ours and raw Zenoh."""

from __future__ import annotations

import time

import pytest

from hysense.bench import bench_floor, floor_raw
from hysense.launch.supervisor import pid_alive


@pytest.mark.e2e
def test_a_floor_run_ticks_through_every_process_and_reaps_them() -> None:
    res = bench_floor.run(json_out=True, argv=["--robots", "2", "--ticks", "100", "--warmup", "5"])
    for runs in (res["runs"], res["raw_runs"]):
        r = runs["2"]
        assert r["ticks"] == 100 and r["rtf"] > 0 and r["tick_ms"] > 0
        # every process of the fleet is there: a router, a world, a coordinator and two agents
        assert {role: len(v) for role, v in r["cpu_ms_per_tick_each"].items()} == \
            {"router": 1, "coordinator": 1, "agent": 2, "world": 1}
        # it did publish and wait, tick after tick (CPU is read in clock ticks of 10 ms: 40 ticks of a world
        # with no work in it could read 0 on a loaded machine)
        assert r["cpu_ms_per_tick_each"]["world"][0] > 0
        assert len(set(r["pids"])) == 5
        deadline = time.monotonic() + 5
        while any(pid_alive(p) for p in r["pids"]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(pid_alive(p) for p in r["pids"]), "a floor process outlived the benchmark"
    assert res["rtf"]["2"] == res["runs"]["2"]["rtf"] and res["raw_rtf"]["2"] == res["raw_runs"]["2"]["rtf"]


def test_bad_robot_counts_are_refused() -> None:
    for bad in (["--robots", "0"], ["--robots", "three"], ["--ticks", "0"]):
        with pytest.raises(SystemExit):
            bench_floor.run(json_out=True, argv=bad)


def test_a_stamp_carries_k_and_the_sender_in_the_size_of_the_message() -> None:
    like = bytes(range(200))
    b = floor_raw._stamp(123_456, 15, like)
    assert len(b) == len(like) and floor_raw._stamp_of(b) == (123_456, 15)
    assert b[12:] == like[12:]

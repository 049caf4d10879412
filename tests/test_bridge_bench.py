"""bench/bench_floor.py --bridge: the floor with the ROS 2 bridge following it, at a rate and every tick."""

from __future__ import annotations

import time

import pytest

from hysense.bench import bench_floor
from hysense.launch.supervisor import pid_alive


@pytest.mark.e2e
def test_the_floor_with_the_bridge_counts_its_cpu_and_what_the_viewer_got() -> None:
    res = bench_floor.run(json_out=True, argv=["--robots", "2", "--ticks", "200", "--warmup", "5", "--bridge",
                                               "--ros2-rate", "0"])
    assert res["ros2_rate"] == 0.0 and set(res["bridge_cost"]) == {"2"}
    r = res["bridge_runs"]["2"]
    assert r["ticks"] == 200 and {role: len(v) for role, v in r["cpu_ms_per_tick_each"].items()} == \
        {"router": 1, "bridge": 1, "coordinator": 1, "agent": 2, "world": 1}
    # every tick: a /clock and a /tf, and each robot's odometry and scan (2·N + 2 a tick), to the viewer
    # (counted when the last measured tick arrives: the bridge may be a few ticks behind)
    assert r["ros_samples"] >= 0.9 * 200 * (2 * 2 + 2)
    assert "python" in r["bridge_threads_ms_per_tick"]  # the bridge's CPU by thread
    deadline = time.monotonic() + 5
    while any(pid_alive(p) for p in r["pids"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(pid_alive(p) for p in r["pids"]), "a floor process outlived the benchmark"


def test_a_negative_rate_is_refused() -> None:
    with pytest.raises(SystemExit):
        bench_floor.run(json_out=True, argv=["--bridge", "--ros2-rate", "-1"])

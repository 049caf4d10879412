"""Exploring an unmapped workspace end to end: no target and no obstacle known beforehand, frontier
exploration; and a coordinator killed mid-run comes back with the coverage grid the agents' logs give."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hysense.agents.log import MeasurementLog, log_path
from hysense.coordinator.coverage import rebuild
from hysense.runtime import coverage as cov
from hysense.runtime.scenario import load_scenario
from tests import launchkit as lk

pytestmark = pytest.mark.e2e

BLIND = ["--known-obstacles", "none", "--known-targets", "none", "--explore", "frontier", "--no-record",
         "--set", "world.step_timeout=30"]


def _grid_from_logs(out: Path, robots: int, grid: dict) -> tuple[np.ndarray, np.ndarray]:
    """(the coordinator's last grid, the grid drawn from scratch from every pose the agents logged up
    to that grid's tick, against every obstacle they logged)."""
    sc = load_scenario(lk.PAPER, seed=0)
    spec = cov.GridSpec((grid["nx"] * grid["cell"], grid["ny"] * grid["cell"]), grid["cell"])
    poses, obstacles = [], {}
    for i in range(robots):
        lg = MeasurementLog(i, log_path(out, i))
        poses += [p[1:] for k, p in sorted(lg.poses.items()) if k <= grid["k"]]
        obstacles.update({o.id: np.asarray(o.polygon, dtype=float) for o in lg.obstacles.values()})
        lg.close()
    assert poses
    want = rebuild(spec, sc.wide.range, sc.wide.fov, poses, list(obstacles.values()))
    return cov.decode_rows(grid["rows"], grid["nx"], grid["ny"]), want


def test_blind_run_completes_without_collisions_and_its_grid_is_its_poses(tmp_path: Path) -> None:
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "1", *BLIND], tmp_path, "blind")
    assert r.code == 0, r
    res = r.result
    assert res["completed"] and res["collisions"] == 0 and res["held_ticks"] == 0, res["reason"]
    assert res["known_obstacles"] == "none" and 0.2 < res["coverage"] <= 1.0
    got, want = _grid_from_logs(r.out, 3, res["coverage_grid"])
    np.testing.assert_array_equal(got, want)


def test_a_killed_coordinator_comes_back_with_the_same_coverage_grid(tmp_path: Path) -> None:
    spec = "kill:coordinator@5"
    # the default step timeout (2 s): a restarted coordinator catches up with the world's ticks
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "1", "--fault", spec, *BLIND[:-2]], tmp_path, "covkill")
    assert r.code == 0, r
    res = r.result
    procs = {(p["role"], p["id"]): p for p in res["processes"]}
    assert procs[("coordinator", "0")]["restarts"] == 1
    f = {x["spec"]: x for x in res["faults"]}[spec]
    assert f["recovered"] is not None and res["collisions"] == 0
    grid = res["coverage_grid"]
    assert grid["k"] * 0.1 > f["injected"]  # (dt = 0.1 s) the grid of a tick after the restart
    got, want = _grid_from_logs(r.out, 3, grid)
    assert want.sum() > 10
    # cell by cell: what the restarted coordinator publishes is what every logged pose has seen
    np.testing.assert_array_equal(got, want)

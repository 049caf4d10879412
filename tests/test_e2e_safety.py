"""The boundary is an obstacle for every part of the planner, end to end: two explorers side by side
next to the top wall of the paper's workspace, so close that the potential field (7) drives them from
the first tick. The neighbour's repulsion alone points robot 0 through the wall; the walls in the field
keep it inside (before they were in it, robot 0 hit the boundary at tick 18 on every seed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.agents.log import MeasurementLog, log_path
from tests import launchkit as lk

pytestmark = pytest.mark.e2e

STARTS = "[[25.0, 49.2, 0.3], [25.5, 48.0, 1.2], [5.0, 5.0, 0.0]]"  # robot 0: 0.8 m from the wall, 0.5 m clear


def test_explorers_pushed_toward_a_wall_by_a_neighbour_stay_off_it(tmp_path: Path) -> None:
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "300", "--policy", "explore-only", "--no-record",
                "--set", f"robots.starts={STARTS}", "--set", "world.time_limit=5",
                "--set", "world.step_timeout=30"], tmp_path, "wall")
    assert r.code in (0, 1), r  # the 5 s time limit ends the mission (failed: not every target classified)
    res = r.result
    assert res["ticks"] >= 50 and res["held_ticks"] == 0, res["reason"]
    assert res["collisions"] == 0, res["collisions_by_type"]
    # they did meet: within ρ0 (2 m between the discs) at the start, and both moved off
    lg = [MeasurementLog(i, log_path(r.out, i)) for i in (0, 1)]
    try:
        p0, p1 = (dict(g.poses) for g in lg)
        first = min(p0)
        assert ((p0[first][1] - p1[first][1]) ** 2 + (p0[first][2] - p1[first][2]) ** 2) ** 0.5 < 2.0 + 0.6
        assert max(p[2] for p in p0.values()) < 50.0 - 0.3  # robot 0's centre: never a radius from the wall
        assert res["distance_per_robot"]["0"] > 1.0 and res["distance_per_robot"]["1"] > 1.0
    finally:
        for g in lg:
            g.close()

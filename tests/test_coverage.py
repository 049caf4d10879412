"""The coverage grid of the wide FOV (runtime/coverage.py, coordinator/coverage.py), its rebuild from the
agents' logs, its wire form, and the frontier value of a milestone (agents/frontier.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hysense.agents import frontier as fr
from hysense.agents.log import MeasurementLog
from hysense.coordinator.core import Coordinator
from hysense.coordinator.coverage import CoverageMap, rebuild
from hysense.runtime import coverage as cov
from hysense.runtime import geometry as geo
from hysense.runtime.messages import AgentLog, Coverage, MessageError, ObstacleInfo, Report
from hysense.runtime.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
OBSTACLES = [geo.rect(8.0, 8.0, 12.0, 11.0), geo.regular_polygon(22.0, 14.0, 2.0, 5), geo.rect(5.0, 20.0, 7.0, 28.0)]


def brute_seen(spec: cov.GridSpec, poses: list[tuple[float, float, float]], radius: float, fov: float,
               obstacles: list[np.ndarray]) -> np.ndarray:
    """Cell by cell, pose by pose, in plain Python: centre within R and fov/2 of the heading, and the
    segment robot → centre meeting no obstacle (Cyrus–Beck clipping, another method than the grid's)."""
    out = np.zeros(spec.shape, dtype=bool)
    for i in range(spec.nx):
        for j in range(spec.ny):
            c = ((i + 0.5) * spec.cell, (j + 0.5) * spec.cell)
            for x, y, th in poses:
                dx, dy = c[0] - x, c[1] - y
                if math.hypot(dx, dy) > radius:
                    continue
                off = math.atan2(dy, dx) - th
                off = math.atan2(math.sin(off), math.cos(off))
                if abs(off) > fov / 2 + 1e-12:
                    continue
                if any(geo.segment_intersects_convex(geo.as_poly(p), (x, y), c) for p in obstacles):
                    continue
                out[i, j] = True
                break
    return out


def scripted_path(n: int = 40) -> list[tuple[float, float, float]]:
    """A robot driving a loop through the obstacles, turning as it goes."""
    out = []
    for s in range(n):
        a = 2 * math.pi * s / n
        x, y = 15.0 + 9.0 * math.cos(a), 16.0 + 8.0 * math.sin(a)
        out.append((x, y, a + math.pi / 2 + 0.3 * math.sin(3 * a)))
    return out


@pytest.mark.parametrize("cell,fov", [(2.0, math.pi), (1.3, 2.0), (5.0, math.pi)])
def test_grid_of_a_scripted_path_equals_brute_force_rasterisation(cell: float, fov: float) -> None:
    spec = cov.GridSpec((30.0, 32.0), cell)
    poses = scripted_path()
    cm = CoverageMap(spec, 6.0, fov)
    for k, p in enumerate(poses):
        cm.observe(0, k, p)
        if k % 7 == 0:
            cm.flush(OBSTACLES)
    cm.flush(OBSTACLES)
    want = brute_seen(spec, poses, 6.0, fov, OBSTACLES)
    assert want.any() and not want.all()
    np.testing.assert_array_equal(cm.grid, want)
    # line of sight matters on this path: without the obstacles more cells are seen
    assert (brute_seen(spec, poses, 6.0, fov, []) & ~want).any()
    # and a cell whose centre lies inside an obstacle is never seen
    assert not (cm.grid & ~cov.free_cells(spec, OBSTACLES)).any()
    np.testing.assert_array_equal(rebuild(spec, 6.0, fov, poses, OBSTACLES), want)


def test_run_length_rows_round_trip_and_a_bad_row_is_refused() -> None:
    rng = np.random.default_rng(3)
    for shape in [(1, 1), (7, 3), (10, 10)]:
        g = rng.random(shape) < 0.4
        g[0, 0] = True
        rows = cov.encode_rows(g)
        np.testing.assert_array_equal(cov.decode_rows(rows, *shape), g)
        assert all(sum(r) == shape[0] for r in rows)
    msg = Coverage(version=1, k=0, cell=5.0, nx=3, ny=2, rows=[[0, 3], [1, 1, 1]], goals={1: (2.0, 3.0)})
    back = Coverage.decode(msg.encode())
    assert back == msg and back.rows == [[0, 3], [1, 1, 1]] and back.goals == {1: (2.0, 3.0)}
    with pytest.raises(ValueError, match="row 1"):  # refused where it is made
        Coverage(version=1, k=0, cell=5.0, nx=3, ny=2, rows=[[0, 3], [1, 1]], goals={})
    import msgpack

    raw = msgpack.unpackb(msg.encode(), strict_map_key=False)
    raw["rows"] = [[0, 3], [1, 1]]
    with pytest.raises(MessageError, match="row 1"):  # and where it arrives
        Coverage.decode(msgpack.packb(raw))


def test_coordinator_rebuilds_the_same_grid_from_the_agents_logs() -> None:
    sc = load_scenario(PAPER, seed=0, overrides=['prior.obstacles="none"']).public()
    obstacle = ObstacleInfo(100, [(20.0, 20.0), (24.0, 20.0), (24.0, 24.0), (20.0, 24.0)])
    live = Coordinator(sc)
    logs = {0: MeasurementLog(0), 1: MeasurementLog(1)}
    for k in range(30):
        for r in (0, 1):
            pose = (10.0 + 0.5 * k + 15 * r, 12.0 + 0.4 * k, 0.8 - 0.1 * k + r)
            obs = [obstacle] if (k, r) == (5, 1) else []
            live.on_report(Report(k=k, robot=r, incarnation=1, pose=pose, vel=(0.0, 0.0), mode="explore",
                                  distance=0.0, new_obstacles=obs, new_targets=[], measurements=[],
                                  goal=(pose[0] + 2, pose[1])))
            logs[r].add(obstacles=obs, pose=(k, *pose))
        live.make_plan(k)
    assert 0.05 < live.coverage.share() < 0.9
    restarted = Coordinator(sc, incarnation=2)
    for lg in logs.values():
        snap = AgentLog.decode(lg.snapshot().encode())
        assert len(snap.poses) == 30
        restarted.on_log(snap, recovery=True)
    restarted.make_plan(30)
    np.testing.assert_array_equal(restarted.coverage.grid, live.coverage.grid)
    # drawing the same poses again changes nothing (no new version either)
    v = restarted.coverage.version
    restarted.on_log(AgentLog.decode(logs[0].snapshot().encode()))
    restarted.make_plan(31)
    assert restarted.coverage.version == v


def test_agent_log_keeps_poses_across_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "agent-0.msgpack"
    lg = MeasurementLog(0, path)
    for k in range(5):
        lg.add(pose=(k, float(k), 2.0, 0.5))
    lg.add(pose=(3, 9.0, 9.0, 9.0))  # a k logged before is kept as it was
    lg.close()
    again = MeasurementLog(0, path)
    assert [p[0] for p in again.snapshot().poses] == [0, 1, 2, 3, 4]
    assert again.poses[3] == (3, 3.0, 2.0, 0.5)


def _view(seen: np.ndarray, goals: dict[int, tuple[float, float]] | None = None) -> fr.CoverageView:
    return fr.CoverageView(cov.GridSpec((40.0, 40.0), 2.0), seen, goals or {}, 1)


def test_frontier_ranks_an_unexplored_region_above_an_explored_one_at_the_same_distance() -> None:
    spec = cov.GridSpec((40.0, 40.0), 2.0)
    seen = spec.empty()
    seen[:10, :] = True  # x < 20 m explored
    view = _view(seen)
    pose = (20.0, 20.0, math.pi / 2)
    ends = np.array([[14.0, 20.0, math.pi], [26.0, 20.0, 0.0]])  # 6 m west (explored), 6 m east
    open_ = fr.open_cells(view, 0, 8.0, cov.free_cells(spec, []))
    g = fr.gains(view, open_, pose, ends, 8.0, math.pi, [])
    v = fr.frontier_value(g, ends[:, :2], pose, 0.6)
    assert g[0] == 0.0 and g[1] > 0.0 and v[1] > v[0]
    # an obstacle that hides the east from the sample sees less there
    wall = [geo.rect(27.0, 10.0, 28.0, 30.0)]
    g_wall = fr.gains(view, open_, pose, ends, 8.0, math.pi, wall)
    assert 0.0 < g_wall[1] < g[1]


def test_a_milestone_in_another_robots_goal_region_is_worth_less() -> None:
    spec = cov.GridSpec((40.0, 40.0), 2.0)
    pose = (20.0, 20.0, math.pi / 2)
    ends = np.array([[14.0, 20.0, math.pi], [26.0, 20.0, 0.0]])
    free = cov.free_cells(spec, [])
    alone = _view(spec.empty())
    shared = _view(spec.empty(), {0: (30.0, 30.0), 1: (30.0, 20.0)})  # robot 1 heads east; 0 is us
    g_alone = fr.gains(alone, fr.open_cells(alone, 0, 8.0, free), pose, ends, 8.0, math.pi, [])
    g_shared = fr.gains(shared, fr.open_cells(shared, 0, 8.0, free), pose, ends, 8.0, math.pi, [])
    assert g_alone[0] == pytest.approx(g_alone[1])  # symmetric without the other robot
    assert g_shared[1] < g_alone[1] and g_shared[0] == pytest.approx(g_alone[0])
    v = fr.frontier_value(g_shared, ends[:, :2], pose, 0.6)
    assert v[1] < v[0]
    # our own goal claims nothing against us
    mine = _view(spec.empty(), {0: (26.0, 20.0)})
    assert fr.gains(mine, fr.open_cells(mine, 0, 8.0, free), pose, ends, 8.0, math.pi, [])[1] == g_alone[1]


def test_nearest_open_cell_when_all_around_is_explored() -> None:
    spec = cov.GridSpec((40.0, 40.0), 2.0)
    seen = np.ones(spec.shape, dtype=bool)
    seen[18, 3] = seen[2, 2] = False
    view = _view(seen)
    open_ = fr.open_cells(view, 0, 8.0, cov.free_cells(spec, []))
    assert fr.nearest_open(view, open_, (30.0, 10.0)) == (18, 3)
    assert fr.nearest_open(view, np.zeros_like(open_), (30.0, 10.0)) is None


def test_a_hole_in_a_robots_poses_asks_for_its_log() -> None:
    """A restarted coordinator that recovered a log up to tick 9 and then first hears of the robot at
    tick 15 (the reports in between went out while it was starting) pulls the log again."""
    sc = load_scenario(PAPER, seed=0).public()
    c = Coordinator(sc, incarnation=2)
    lg = MeasurementLog(0)
    for k in range(10):
        lg.add(pose=(k, 10.0 + k, 10.0, 0.0))
    c.on_log(AgentLog.decode(lg.snapshot().encode()), recovery=True)

    def rep(k: int) -> Report:
        return Report(k=k, robot=0, incarnation=1, pose=(30.0, 10.0, 0.0), vel=(0.0, 0.0), mode="explore",
                      distance=0.0, new_obstacles=[], new_targets=[], measurements=[])

    assert c.on_report(rep(15)) is True
    assert c.coverage.missing(0, 16) is None and c.on_report(rep(16)) is False
    fresh = Coordinator(sc)
    assert fresh.on_report(rep(0)) is False and fresh.on_report(rep(1)) is False

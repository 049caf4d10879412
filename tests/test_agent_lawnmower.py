"""The lawnmower baseline: strips and lanes that cover the workspace, followed with the same tree."""

from __future__ import annotations

import numpy as np

from hysense.agents import policies
from hysense.agents.automaton import waypoint_index
from hysense.runtime import geometry as geo
from hysense.runtime.fov import reduced_fov
from hysense.runtime.scenario import load_scenario
from hysense.runtime.sections import AccurateCfg
from tests.test_agent_sim import make_bot, run


def test_strips_and_lanes_cover_the_workspace() -> None:
    size = (50.0, 40.0)
    spacing = policies.fov_width(reduced_fov(AccurateCfg(), (0.0, 1.0)).polygon_local)
    assert 5.0 < spacing < 7.0  # 2·7 m·sin(0.45), less the polygon's inscription
    lanes = []
    for rid in range(3):
        wp = policies.lawnmower_waypoints(size, 3, rid, spacing)
        xs = wp[:, 0]
        assert np.all((xs >= 50 * rid / 3) & (xs <= 50 * (rid + 1) / 3))  # inside its own strip
        assert np.all(wp[0::2, 1] != wp[1::2, 1]) and np.all(wp[0::2, 0] == wp[1::2, 0])  # lanes along y
        lanes.extend(np.unique(xs))
    pts = np.linspace(0, 50, 501)
    gap = np.min(np.abs(pts[:, None] - np.asarray(lanes)[None]), axis=1)
    assert gap.max() <= spacing / 2 + 1e-9  # every x is within half an FOV width of a lane
    assert [waypoint_index(4, i) for i in range(8)] == [0, 1, 2, 3, 2, 1, 0, 1]  # back and forth


def test_lawnmower_robot_sweeps_its_strip_without_collision() -> None:
    sc = load_scenario("scenarios/paper.toml")
    polys = [geo.as_poly(o.polygon) for o in sc.obstacles]
    spacing = policies.fov_width(reduced_fov(sc.accurate, (0.0, 1.0)).polygon_local)
    wp = policies.lawnmower_waypoints(sc.world.size, 3, 1, spacing)
    bot = make_bot((20.0, 2.0, 1.5), sc.world.size, polys, seed=1, policy="lawnmower")
    bot.ctx.waypoints, _ = policies.lawnmower_start(wp, (20.0, 2.0))
    xs = []
    for _ in range(60):
        run([bot], polys, sc.world.size, 40)
        xs.append(bot.pose[0])
    assert bot.state.waypoint >= len(wp)  # the whole sweep, lane by lane
    assert not bot.collided
    assert 50 / 3 - 3 < min(xs) and max(xs) < 100 / 3 + 3  # its strip, give or take a detour

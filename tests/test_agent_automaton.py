"""Modes and transitions of the hybrid automaton (Fig. 2) on events, one step at a time."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents import automaton as am
from hysense.agents.potential import Neighbour
from hysense.runtime import geometry as geo
from tests.test_agent_sim import SCAN, make_bot

OPEN = np.full(16, 10.0)


def _inputs(t: float = 0.0, pose: tuple[float, float, float] = (10.0, 10.0, 0.0), **kw: object) -> am.Inputs:
    base = dict(t=t, pose=pose, vel=(0.0, 0.0), scan_angles=SCAN, scan_ranges=OPEN)
    base.update(kw)
    return am.Inputs(**base)  # type: ignore[arg-type]


def test_assignment_switches_to_exploit_and_release_back_to_explore() -> None:
    bot = make_bot((10.0, 10.0, 0.0), (30.0, 30.0), [])
    tv = am.TargetView(3, geo.rect(20, 20, 21, 21), (0.0, 1.0), 0.7)
    s, d = am.step(bot.state, _inputs(), bot.ctx)
    assert d.mode == am.EXPLORE and d.tree_updated and d.goal is not None
    s, d = am.step(s, _inputs(0.1, assigned=[tv]), bot.ctx)
    assert d.mode == am.EXPLOIT and "assigned [3]" in d.events and d.tree_updated
    s, d = am.step(s, _inputs(0.2, assigned=[tv]), bot.ctx)
    assert d.mode == am.EXPLOIT and not d.tree_updated  # the tree only updates near its new root
    s, d = am.step(s, _inputs(0.3), bot.ctx)
    assert d.mode == am.EXPLORE and "released [3]" in d.events
    s, d = am.step(s, _inputs(0.4, done=True), bot.ctx)
    assert d.mode == am.IDLE and d.v == 0.0 and d.w == 0.0 and "goal reached" in d.events


def test_neighbour_priority_exploiters_ignore_explorers() -> None:
    bot = make_bot((10.0, 10.0, 0.0), (30.0, 30.0), [])
    tv = am.TargetView(3, geo.rect(20, 20, 21, 21), (0.0, 1.0), 0.7)
    explorer_near = [Neighbour((11.5, 10.0), exploiting=False)]  # C-space distance 0.9 m < ρ0
    s, d = am.step(bot.state, _inputs(neighbours=explorer_near), bot.ctx)
    assert d.avoiding  # an explorer yields to everyone (7)
    s, d = am.step(am.AgentState(), _inputs(neighbours=explorer_near, assigned=[tv]), bot.ctx)
    assert not d.avoiding  # an exploiter ignores explorers (11) and follows its tree
    s2, d2 = am.step(am.AgentState(), _inputs(neighbours=[Neighbour((11.0, 10.0), False)], assigned=[tv]), bot.ctx)
    assert d2.avoiding  # ... unless one is within rho_safe (0.4 m < 0.6 m): the safety net
    s, d = am.step(s, _inputs(0.1, neighbours=[Neighbour((11.2, 10.0), exploiting=True)], assigned=[tv]),
                   bot.ctx)
    assert d.avoiding and d.v >= 0.0


def test_blocked_everywhere_rotates_in_place_then_moves_on() -> None:
    bot = make_bot((10.0, 10.0, 0.0), (30.0, 30.0), [])
    blocked = np.full(16, 0.6)
    blocked[:4] = 0.9  # the right side is a little more open
    s, d = am.step(bot.state, _inputs(scan_ranges=blocked), bot.ctx)
    assert d.rotating and d.v == 0.0 and d.w < 0 and "rotate in place" in d.events
    s, d = am.step(s, _inputs(0.1, pose=(10.0, 10.0, -math.pi / 2)), bot.ctx)
    assert not d.rotating and d.goal is not None


def test_a_new_obstacle_across_the_committed_path_forces_a_new_tree() -> None:
    bot = make_bot((5.0, 10.0, 0.0), (30.0, 30.0), [])
    ahead = np.full(16, 10.0)
    s, d = am.step(bot.state, _inputs(pose=(5.0, 10.0, 0.0), scan_ranges=ahead), bot.ctx)
    goal = d.goal
    assert goal is not None
    # an obstacle detected right on the committed path
    path = s.tree.committed_path
    mid = path[len(path) // 2, :2]
    bot.ctx.km.add_obstacle(99, geo.regular_polygon(mid[0], mid[1], 0.3, 6))
    s, d = am.step(s, _inputs(0.1, pose=(5.0, 10.0, 0.0), scan_ranges=ahead, map_changed=True), bot.ctx)
    assert "path blocked" in d.events and d.tree_updated
    new_path = s.tree.committed_path
    if new_path is not None:
        assert bot.ctx.km.polyline_free(new_path[:, :2])


def test_exploiter_holds_still_while_measuring_but_not_behind_a_wall() -> None:
    tv = am.TargetView(3, geo.rect(14.5, 9.5, 15.5, 10.5), (0.0, 1.0), 0.7)
    bot = make_bot((10.0, 10.0, 0.0), (30.0, 30.0), [])
    bot.ctx.km.add_target(3, tv.polygon, tv.z_range)
    s, d = am.step(bot.state, _inputs(assigned=[tv]), bot.ctx)
    assert d.v == 0.0 and d.w == 0.0 and "measuring" in d.events  # 4.5 m ahead, in the accurate FOV
    s, d = am.step(s, _inputs(0.1, pose=(10.0, 10.0, math.pi), assigned=[tv]), bot.ctx)
    assert not s.measuring and d.goal is not None  # facing away: it moves to view it again
    walled = make_bot((10.0, 10.0, 0.0), (30.0, 30.0), [geo.rect(12.0, 8.0, 12.5, 12.0)])
    s, d = am.step(walled.state, _inputs(assigned=[tv]), walled.ctx)
    assert not s.measuring  # in the FOV's reach but occluded: no measurement to wait for

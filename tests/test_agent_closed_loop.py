"""Offline closed loops (no processes): the agent's automaton + a kinematic integrator + a ray-cast
range fan against the map, all in tests/test_agent_sim.py."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents import automaton as am
from hysense.agents.value import ctarget_distance
from hysense.runtime import geometry as geo
from hysense.runtime.fov import reduced_fov
from hysense.runtime.sections import AccurateCfg
from tests.test_agent_sim import make_bot, run

MAZE = [geo.rect(0, 7.5, 22, 8.5), geo.rect(8, 15.5, 30, 16.5), geo.rect(0, 23.5, 22, 24.5), geo.rect(14, 3, 15, 7.5)]


def test_one_robot_crosses_a_maze_to_a_far_region_without_collision() -> None:
    size = (30.0, 30.0)
    target = am.TargetView(0, geo.rect(4, 27, 5, 28), (0.0, 1.0), 0.8)
    rf = reduced_fov(AccurateCfg(), target.z_range)
    bot = make_bot((3.0, 3.0, 0.0), size, MAZE, seed=4)
    arrived = False
    for _ in range(100):
        run([bot], MAZE, size, 50, assigned={0: [target]})
        # the far region: past the last wall, with the target in the accurate FOV
        if bot.pose[1] > 24.5 and ctarget_distance(rf.polygon_local, target.polygon, bot.pose[None])[0] == 0:
            arrived = True
            break
    assert arrived, f"stuck at {bot.pose}"
    assert not bot.collided and bot.min_clear > 0.0
    assert bot.travelled > 50.0  # the serpentine, not a straight line of 24 m


def test_exploring_robot_covers_the_paper_map_without_collision() -> None:
    from hysense.runtime.scenario import load_scenario

    sc = load_scenario("scenarios/paper.toml")
    polys = [geo.as_poly(o.polygon) for o in sc.obstacles] + \
        [geo.as_poly(t.polygon) for t in sc.targets if t.grounded]
    bot = make_bot((2.0, 2.0, 0.5), sc.world.size, polys, seed=0)
    cells = set()
    for _ in range(40):
        run([bot], polys, sc.world.size, 50)
        cells.add((int(bot.pose[0] // 10), int(bot.pose[1] // 10)))
        assert bot.state.mode == am.EXPLORE
    assert not bot.collided
    assert bot.travelled > 120.0  # 200 s of sim time: it keeps moving, nowhere stuck
    assert len(cells) >= 6  # of the 25 squares of 10 m


def test_two_robots_on_a_head_on_course_pass_each_other() -> None:
    size = (20.0, 20.0)
    a = make_bot((4.0, 10.0, 0.0), size, [], seed=1)
    b = make_bot((16.0, 10.0, math.pi), size, [], seed=2)
    goal_a = am.TargetView(0, geo.rect(18.5, 9.5, 19.5, 10.5), (0.0, 1.0), 1.0)
    goal_b = am.TargetView(1, geo.rect(0.5, 9.5, 1.5, 10.5), (0.0, 1.0), 1.0)
    closest = math.inf
    avoided = False
    for _ in range(60):
        run([a, b], [], size, 10, assigned={0: [goal_a], 1: [goal_b]})
        closest = min(closest, float(np.hypot(*(a.pose[:2] - b.pose[:2]))))
        avoided |= a.state.avoiding or b.state.avoiding
    assert avoided  # the potential field took over
    assert not a.collided and not b.collided and closest > 0.6
    assert a.pose[0] > b.pose[0] + 2.0  # they got past each other (and then stand measuring their goals)


def test_exploit_drives_the_accurate_fov_onto_the_target_and_stands_off_an_airborne_one() -> None:
    size = (30.0, 30.0)
    acc = AccurateCfg()
    for z, start in (((2.5, 3.5), (3.0, 3.0, 0.0)), ((0.0, 1.0), (26.0, 4.0, 2.0))):
        poly = geo.rect(15, 20, 16, 21)
        target = am.TargetView(7, poly, z, 0.8)
        obstacles = [geo.rect(10, 12, 20, 13)]
        known = obstacles + ([poly] if z[0] < 0.5 else [])
        bot = make_bot(start, size, known, seed=3)
        rf = reduced_fov(acc, z)
        seen_at = None
        for k in range(3000):
            run([bot], known, size, 1, assigned={0: [target]})
            if ctarget_distance(rf.polygon_local, poly, bot.pose[None])[0] == 0.0:
                seen_at = k
                break
        assert seen_at is not None, f"target band {z} never in view; robot at {bot.pose}"
        d = float(geo.point_polygon_distance(poly, bot.pose[None, :2])[0])
        if z[0] > 1.0:
            assert d >= rf.r_near - 1.0  # it stands off: the target is not in the near blind zone
        assert not bot.collided


def test_explorers_near_a_corner_stay_inside_the_workspace() -> None:
    """Three explorers (16) started close together near the corner (50, 50) of the paper's workspace:
    (16) sends each to the farthest feasible milestone, the neighbours put them in the potential field
    (7), and the field must keep them off the boundary walls as off any other obstacle."""
    size = (50.0, 50.0)
    for trial in range(10):
        rng = np.random.default_rng(trial)
        starts: list[tuple[float, float, float]] = []
        while len(starts) < 3:
            p = (rng.uniform(43, 49.5), rng.uniform(43, 49.5), rng.uniform(-math.pi, math.pi))
            if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 1.0 for q in starts):
                starts.append(p)
        bots = [make_bot(p, size, [], seed=trial * 10 + i, policy="explore-only") for i, p in enumerate(starts)]
        run(bots, [], size, 40)
        for i, b in enumerate(bots):
            assert not b.collided, (trial, i, b.pose, b.min_clear)
        assert sum(b.travelled for b in bots) > 3.0  # they do move

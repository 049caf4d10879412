"""Feasibility against the robot's known map: the planner never commits to a path that crosses it."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents.control import Gains, Limits
from hysense.agents.known_map import KnownMap
from hysense.agents.tree import LocalTree, expand
from hysense.agents.value import explore_value
from hysense.runtime import geometry as geo
from hysense.runtime.sections import PlannerCfg

LIM = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.2)


def _true_clearance(pts: np.ndarray, polys: list[np.ndarray], size: tuple[float, float]) -> np.ndarray:
    w, h = size
    d = np.minimum(np.minimum(pts[:, 0], w - pts[:, 0]), np.minimum(pts[:, 1], h - pts[:, 1]))
    for p in polys:
        d = np.minimum(d, geo.point_polygon_distance(p, pts))
    return d


def _densify(path: np.ndarray, step: float = 0.02) -> np.ndarray:
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / step)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(out)


def test_known_map_segment_checks_agree_with_brute_force() -> None:
    rng = np.random.default_rng(7)
    size = (20.0, 20.0)
    polys = [geo.regular_polygon(*rng.uniform(3, 17, 2), rng.uniform(0.8, 2.0), int(rng.integers(3, 7)),
                                 rng.uniform(0, 3)) for _ in range(6)]
    km = KnownMap(size, 0.3, margin=0.1)
    for i, p in enumerate(polys):
        km.add_obstacle(i, p)
    a = rng.uniform(0.5, 19.5, (400, 2))
    b = a + rng.normal(0, 0.4, (400, 2))
    got = km.segments_free(a, b)
    want = np.array([_true_clearance(_densify(np.stack([x, y]), 0.005), polys, size).min() >= 0.4 - 1e-3
                     for x, y in zip(a, b, strict=True)])
    clear_margin = np.array([abs(_true_clearance(_densify(np.stack([x, y]), 0.005), polys, size).min() - 0.4)
                             for x, y in zip(a, b, strict=True)])
    decided = clear_margin > 5e-3  # leave out the razor-thin cases of the dense sampling
    assert np.array_equal(got[decided], want[decided])
    assert want.any() and (~want).any()
    # an airborne target is no obstacle; a grounded one is
    assert not km.add_target(50, geo.rect(1, 1, 2, 2), (2.5, 3.5))
    assert km.add_target(51, geo.rect(1, 1, 2, 2), (0.0, 1.0))


def test_planner_never_commits_to_a_path_that_crosses_the_known_map() -> None:
    rng = np.random.default_rng(3)
    size = (30.0, 30.0)
    pl = PlannerCfg()
    r = 0.3
    infl = r + pl.margin
    committed = 0
    for trial in range(12):
        polys = [geo.regular_polygon(*rng.uniform(2, 28, 2), rng.uniform(0.8, 3.0), int(rng.integers(3, 8)),
                                     rng.uniform(0, 3)) for _ in range(14)]
        km = KnownMap(size, r, margin=pl.margin)
        for i, p in enumerate(polys):
            km.add_obstacle(i, p)
        for _ in range(6):
            for _ in range(200):
                xy = rng.uniform(1, 29, 2)
                if _true_clearance(xy[None], polys, size)[0] > infl + 0.05:
                    break
            pose = (float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
            vel = (float(rng.uniform(0, 1)), float(rng.uniform(-0.5, 0.5)))
            # a scan that lies (all open): feasibility must come from the known map alone
            angles = np.linspace(-math.pi / 2, math.pi / 2, 16)
            exp = expand(pose, vel, angles, np.full(16, 10.0), km, lambda e, q, p=pose: explore_value(q, p),
                         np.random.default_rng(trial), cfg=pl, gains=Gains.from_cfg(pl), lim=LIM)
            tree = LocalTree()
            if not tree.commit(pose, exp, 0.0):
                continue
            committed += 1
            path = _densify(tree.committed_path[:, :2])
            assert _true_clearance(path, polys, size).min() >= infl - 1e-6
            # every infeasible sample that was reached must indeed collide somewhere on its path
            for i in np.flatnonzero(exp.rollout.reached & ~exp.feasible)[:5]:
                p = exp.rollout.path(int(i))[:, :2]
                end = exp.rollout.end[int(i)]
                tip = end[:2] + 1.0 * np.array([math.cos(end[2]), math.sin(end[2])])
                full = _densify(np.vstack([p, tip[None]]))
                assert _true_clearance(full, polys, size).min() < infl + 1e-6
    assert committed >= 40


def test_a_robot_pushed_into_the_inflation_zone_may_leave_it_but_not_go_deeper() -> None:
    km = KnownMap((20.0, 20.0), 0.3, margin=0.1)
    km.add_obstacle(0, geo.rect(10.0, 0.0, 11.0, 20.0))
    start = np.array([9.65, 10.0])  # 0.35 m from the wall: inside r + margin = 0.4, not touching
    away = np.stack([start - [0.1 * i, 0.0] for i in range(6)])[:, None, :]
    along = np.stack([start + [0.0, 0.1 * i] for i in range(6)])[:, None, :]
    closer = np.stack([start + [0.02 * i, 0.0] for i in range(6)])[:, None, :]
    free = [bool(km.paths_free(p, np.array([5]))[0]) for p in (away, along, closer)]
    assert free == [True, False, False]

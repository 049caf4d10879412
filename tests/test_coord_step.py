"""coordinator/step.py on its own: what a plan carries (the map and the coverage grid when they
changed, all of both in the first plan and after a join), that a step calls the core as the local
engine does, and Done's repetition schedule."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from hysense.coordinator.core import Coordinator
from hysense.coordinator.step import PlanOut, Repeats, summary
from hysense.runtime.messages import Done, ObstacleInfo, Report
from hysense.runtime.scenario import Scenario, load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(PAPER, seed=0).public()


def report(robot: int, k: int, x: float, obstacles: tuple[ObstacleInfo, ...] = ()) -> Report:
    return Report(k=k, robot=robot, incarnation=1, pose=(x, 2.0, 0.0), vel=(0.0, 0.0), mode="explore",
                  distance=float(k), new_obstacles=list(obstacles), new_targets=[], measurements=[])


def square(oid: int, x: float) -> ObstacleInfo:
    return ObstacleInfo(oid, [(x, 30.0), (x + 1.0, 30.0), (x + 1.0, 31.0), (x, 31.0)])


def core_of(scenario: Scenario) -> Coordinator:
    c = Coordinator(scenario, incarnation=1)
    for r in range(3):
        c.on_robot_joined(r, 1)
    return c


def test_plans_carry_the_map_and_grid_when_they_changed_and_all_of_both_after_a_join(scenario: Scenario) -> None:
    out = PlanOut(core_of(scenario), frontier=True)
    first = out.step(0)
    assert first.sent.known_map == out.map_msg and first.sent.coverage == out.cov_msg  # the first plan: all
    assert first.sent.known_map is not None and first.sent.known_map.version == first.plan.obstacles_version

    out.core.on_report(report(0, 1, 10.0))  # a pose: new cells seen, the map as it was
    s1 = out.step(1)
    assert s1.known_map is None and s1.sent.known_map is None
    assert s1.coverage is not None and s1.sent.coverage == s1.coverage
    assert s1.coverage.version == s1.plan.coverage_version > first.plan.coverage_version

    s2 = out.step(2)  # nothing changed: nothing carried
    assert (s2.sent.known_map, s2.sent.coverage, s2.known_map, s2.coverage) == (None, None, None, None)

    out.core.on_report(report(0, 3, 10.0, (square(900, 40.0),)))  # a new obstacle, the same pose
    s3 = out.step(3)
    assert s3.known_map is not None and s3.sent.known_map == s3.known_map
    assert s3.known_map.version == s3.plan.obstacles_version > first.plan.obstacles_version
    assert [o.id for o in s3.known_map.obstacles][-1] == 900

    out.joined()  # an agent joined: the next plan carries the whole map and grid, once
    s4 = out.step(4)
    assert s4.known_map is None and s4.coverage is None  # (nothing new for the latched keys)
    assert s4.sent.known_map == s3.known_map and s4.sent.coverage == out.cov_msg
    assert out.step(5).sent.known_map is None


def test_without_frontier_plans_never_carry_the_grid(scenario: Scenario) -> None:
    out = PlanOut(core_of(scenario), frontier=False)
    assert out.step(0).sent.coverage is None
    out.core.on_report(report(1, 1, 20.0))
    s = out.step(1)
    assert s.coverage is not None and s.sent.coverage is None  # (the grid still goes out on its own key)


def test_a_step_calls_the_core_as_the_local_engine_does(scenario: Scenario) -> None:
    """make_plan(k), done(k), drain_events(): the same plans, Done and events as a bare core's."""
    out = PlanOut(core_of(scenario), frontier=True)
    bare = core_of(scenario)
    for k in range(6):
        for c in (out.core, bare):
            c.on_report(report(k % 3, k, 5.0 + 2.0 * k, (square(800 + k, 2.0 * k),) if k % 2 else ()))
        step = out.step(k)
        plan, done, events = bare.make_plan(k), bare.done(k), bare.drain_events()
        assert step.plan == plan and step.done == done and step.events == events
        assert msgspec.structs.replace(step.sent, known_map=None, coverage=None) == plan


def test_done_is_put_three_times_apart_once_held_and_kept() -> None:
    rep = Repeats(3, 0.2)
    assert rep.due(0.0) is None  # nothing held yet
    first = Done(k=7, t=0.7, reason="goal", classified=6)
    rep.hold(first)
    rep.hold(Done(k=8, t=0.8, reason="goal", classified=6))  # the first one held stays
    times = [0.0, 0.1, 0.2, 0.25, 0.4, 0.7, 5.0]
    sent = [t for t in times if rep.due(t) is not None]
    assert sent == [0.0, 0.2, 0.4]
    assert rep.payload == first.encode() and rep.sent == 3


def test_summary_counts_what_the_core_fused(scenario: Scenario) -> None:
    c = core_of(scenario)
    st, line = summary(c, asked=4, answered=3, srtt=0.0025)
    assert st == c.status(0)
    assert "0 fused" in line and "4 report(s) asked for (3 answered, round trip 2.50 ms)" in line

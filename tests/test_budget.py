"""The budget mission on the pure coordinator core, driven with scripted reports (no processes): where
the budget stop fires, the score and curve of a scripted run against a hand count, ``max_reads``, and
the scenario's refusal of bad budgets."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from hysense.coordinator.core import Coordinator
from hysense.launch.score import correct_and_wrong, score, score_curve, starting_beliefs
from hysense.runtime.cfgparse import ScenarioError
from hysense.runtime.messages import Measurement, Report
from hysense.runtime.scenario import Scenario, load_scenario

SCEN = Path(__file__).resolve().parents[1] / "scenarios"


def budget_scenario(n_targets: int = 3, **mission: object) -> Scenario:
    """paper.toml's public view with its first n targets, a budget stop and ``mission`` keys."""
    sc = load_scenario(SCEN / "paper.toml", seed=0).public()
    m = dataclasses.replace(sc.mission, stop="budget", **mission)  # type: ignore[arg-type]
    return dataclasses.replace(sc, mission=m, targets=sc.targets[:n_targets])


def report(robot: int, k: int, distance: float, ms: tuple[Measurement, ...] = (),
           pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Report:
    return Report(k=k, robot=robot, incarnation=1, pose=pose, vel=(0.0, 0.0), mode="explore",  # type: ignore[arg-type]
                  distance=distance, new_obstacles=[], new_targets=[], measurements=list(ms))


def acc(robot: int, seq: int, target: int, z: int, k: int, cond: int = 0) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor="accurate", z=z,  # type: ignore[arg-type]
                       condition=cond, k=k, t=k * 0.1)


def drive(c: Coordinator, ticks: int, speed: float, script: dict[int, list[Measurement]] | None = None,
          robots: int = 2) -> int | None:
    """Lockstep ticks 0…ticks−1: every robot reports (``speed`` m per tick each), the scripted
    measurements of robot 0 at their tick, then the plan and the stop check. Returns Done's k."""
    script = script or {}
    for r in range(robots):
        c.on_robot_joined(r, 1)
    for k in range(ticks):
        for r in range(robots):
            ms = tuple(m for m in script.get(k, []) if m.robot == r)
            c.on_report(report(r, k, speed * k, ms))
        c.make_plan(k)
        d = c.done(k)
        if d is not None:
            return d.k
    return None


def test_the_distance_budget_stops_the_mission_at_the_tick_it_is_spent() -> None:
    # two robots at 0.3 m a tick each: the team has driven 0.6·k m at tick k, 12 m first at k = 20
    c = Coordinator(budget_scenario(budget=12.0), incarnation=1)
    assert drive(c, 100, 0.3) == 20
    d = c.done(20)
    assert d is not None and d.reason == "budget" and d.k == 20
    assert c.total_distance() == pytest.approx(12.0)
    # one tick short of the budget it has not stopped
    c2 = Coordinator(budget_scenario(budget=12.0 + 1e-6), incarnation=1)
    assert drive(c2, 100, 0.3) == 21


def test_the_time_budget_stops_at_its_tick_and_the_first_budget_spent_wins() -> None:
    c = Coordinator(budget_scenario(budget_time=2.5), incarnation=1)  # dt = 0.1 s: k = 25
    assert drive(c, 100, 0.3) == 25
    c = Coordinator(budget_scenario(budget=6.0, budget_time=2.5), incarnation=1)  # 6 m at k = 10
    assert drive(c, 100, 0.3) == 10 and c.done(10).reason == "budget"  # type: ignore[union-attr]


def test_every_known_target_classified_ends_a_budget_mission_early_as_goal() -> None:
    # two targets, two consistent good-condition readings each reach τ = 0.95 (0.992 and 0.998)
    script = {3: [acc(0, 0, 0, 1, 3)], 4: [acc(0, 1, 0, 1, 4)], 7: [acc(0, 2, 1, 0, 7)], 9: [acc(0, 3, 1, 0, 9)]}
    c = Coordinator(budget_scenario(n_targets=2, budget=1000.0), incarnation=1)
    assert drive(c, 100, 0.3, script) == 9
    assert c.done(9).reason == "goal"  # type: ignore[union-attr]


def test_with_targets_still_to_find_only_the_budget_ends_the_mission() -> None:
    from hysense.runtime.messages import TargetInfo

    sc = load_scenario(SCEN / "paper.toml", seed=0, overrides=['prior.targets="none"']).public()
    assert sc.targets == () and sc.prior.targets == ()
    sc = dataclasses.replace(sc, mission=dataclasses.replace(sc.mission, stop="budget", budget=20.0))
    c = Coordinator(sc, incarnation=1)
    c.on_robot_joined(0, 1)
    square = [(3.0, 3.0), (4.0, 3.0), (4.0, 4.0), (3.0, 4.0)]
    c.on_report(msgspec.structs.replace(report(0, 0, 0.0), new_targets=[TargetInfo(0, square, (0.0, 1.0))]))
    c.make_plan(0)
    assert c.done(0) is None
    for k in (1, 2):  # the one target found is classified ...
        c.on_report(report(0, k, 0.0, (acc(0, k, 0, 1, k),)))
        c.make_plan(k)
    assert c.reg.classified() == [0]
    assert c.done(2) is None  # ... but others may be out there: the mission goes on to its budget
    c.on_report(report(0, 3, 20.0))
    c.make_plan(3)
    assert c.done(3).reason == "budget"  # type: ignore[union-attr]


def test_score_and_curve_of_a_scripted_run_equal_a_hand_count() -> None:
    """Truth: target 0 is class 1, target 1 class 2, target 2 class 0. Readings (good condition):
    target 0 reads z = 1 at k = 1 and 2 (b = 0.891, then 0.992 ≥ τ: confirmed at k = 2); target 1
    reads z = 0 at k = 3 and 4 (0.939, then 0.998 on class 0: wrong at k = 4); target 2 reads z = 0
    once at k = 5 (0.939 < τ: neither). Two robots at 0.5 m a tick each; budget 10 m: Done at k = 10."""
    truth = {0: 1, 1: 2, 2: 0}
    script = {1: [acc(0, 0, 0, 1, 1)], 2: [acc(0, 1, 0, 1, 2)], 3: [acc(0, 2, 1, 0, 3)], 4: [acc(0, 3, 1, 0, 4)],
              5: [acc(0, 4, 2, 0, 5)]}
    sc = budget_scenario(budget=10.0, wrong_cost=0.5)
    c = Coordinator(sc, incarnation=1)
    assert drive(c, 50, 0.5, script) == 10
    state = c.state(10)
    rows = score_curve(state.curve, starting_beliefs(sc), truth, sc.coordinator.tau)
    # by hand: [tick, team distance, confirmed, wrong]; the first row is every target's start, the last Done's
    hand = [[0, 0.0, 0, 0], [1, 1.0, 0, 0], [2, 2.0, 1, 0], [3, 3.0, 1, 0], [4, 4.0, 1, 1], [5, 5.0, 1, 1],
            [10, 10.0, 1, 1]]
    assert [r[:4] for r in rows] == hand
    # the changed targets per row, and the beliefs after them
    assert [[ch.target for ch in row.changes] for row in state.curve] == [[0, 1, 2], [0], [0], [1], [1], [2], []]
    b0 = np.array([0.04, 0.90, 0.07]) ** 2 / np.sum(np.array([0.04, 0.90, 0.07]) ** 2)
    assert state.curve[2].changes[0].top == pytest.approx(b0.max(), abs=1e-12)
    assert state.curve[2].changes[0].map_class == 1

    def h(b: np.ndarray) -> float:
        return float(-(b * np.log2(b)).sum())

    one = np.array([0.92, 0.03, 0.03]) / 0.98
    two = np.array([0.92, 0.03, 0.03]) ** 2 / np.sum(np.array([0.92, 0.03, 0.03]) ** 2)
    assert rows[0][4] == pytest.approx(3 * math.log2(3), abs=1e-3)  # three uniform beliefs
    assert rows[-1][4] == pytest.approx(h(b0) + h(two) + h(one), abs=1e-3)
    # the last row is the final state: confirmed and wrong as result.json counts them, and the score
    beliefs = {j: list(b) for j, b in state.beliefs.items()}
    assert correct_and_wrong(beliefs, truth, sc.coordinator.tau) == (1, 1, 2)
    assert score(1, 1, sc.mission.wrong_cost) == 0.5
    # after Done: a late measurement of the mission (taken at k = 9) is a row at Done's tick and distance
    c.on_report(report(0, 11, 20.0, (acc(0, 5, 2, 0, 9),)))
    c.make_plan(11)
    late = c.state(11).curve[-1]
    assert (late.k, late.distance, [ch.target for ch in late.changes]) == (10, 10.0, [2])


def test_max_reads_passes_over_a_target_that_had_its_readings() -> None:
    """greedy-nearest with one robot next to target 0 (at (4, 4)) and target 1 far away: two
    conflicting readings leave target 0 in doubt; without a cap the robot stays on it, with
    max_reads = 2 it is sent to the other target."""
    sc = load_scenario(SCEN / "paper.toml", seed=0, overrides=['mission.policy="greedy-nearest"']).public()
    sc = dataclasses.replace(sc, targets=sc.targets[:2])
    assert sc.targets[0].polygon[0] == (3.4, 3.4) and sc.targets[1].polygon[0] == (15.4, 14.4)
    for cap, want in ((None, [0]), (2, [1]), (3, [0])):
        s = dataclasses.replace(sc, coordinator=dataclasses.replace(sc.coordinator, max_reads=cap))
        c = Coordinator(s, incarnation=1)
        c.on_robot_joined(0, 1)
        c.on_report(report(0, 0, 0.0, pose=(2.0, 2.0, 0.0)))
        assert c.make_plan(0).assignments == {0: [0]}
        c.on_report(report(0, 1, 0.0, (acc(0, 0, 0, 0, 1), acc(0, 1, 0, 1, 1)), pose=(2.0, 2.0, 0.0)))
        assert c.reg.targets[0].belief.n_accurate == 2 and c.reg.targets[0].belief.top < s.coordinator.tau
        assert c.make_plan(1).assignments == {0: want}, cap


@pytest.mark.parametrize("override,field", [
    ('mission.stop="budget"', "mission.budget"),  # a budget stop without either budget
    ("mission.budget=-5", "mission.budget"),
    ("mission.budget=0", "mission.budget"),
    ("mission.budget=nan", "mission.budget"),
    ("mission.budget_time=-1", "mission.budget_time"),
    ("mission.budget_time=inf", "mission.budget_time"),
    ("mission.budget_time=901", "mission.budget_time"),  # beyond world.time_limit
    ("mission.wrong_cost=-1", "mission.wrong_cost"),
    ("coordinator.max_reads=0", "coordinator.max_reads"),
    ("coordinator.max_reads=1.5", "coordinator.max_reads"),
])
def test_bad_budgets_are_refused_naming_the_field(override: str, field: str) -> None:
    base = "survey.toml" if "stop" in override else "budget.toml"
    with pytest.raises(ScenarioError) as e:
        load_scenario(SCEN / base, overrides=[override])
    assert e.value.field == field


def test_budget_toml_resolves_a_drawn_map_with_the_budget_stop() -> None:
    a, b = load_scenario(SCEN / "budget.toml", seed=100), load_scenario(SCEN / "budget.toml", seed=101)
    assert len(a.targets) == 36 and len(a.obstacles) == 8 and a.robots.count == 3
    assert a.mission.stop == "budget" and a.mission.budget and a.coordinator.tau == 0.95
    assert a.generate is not None and [t.polygon for t in a.targets] != [t.polygon for t in b.targets]
    assert all(t.condition_known and t.survey is not None for t in a.targets)
    capped = load_scenario(SCEN / "budget.toml", seed=100, overrides=["coordinator.max_reads=3"])
    assert capped.coordinator.max_reads == 3


def test_the_curve_replays_to_the_final_beliefs_of_a_random_run() -> None:
    """Whatever arrives (wide and accurate readings, duplicates, a log pulled mid-run), the targets'
    last entries in the curve are their final beliefs: no change is missed."""
    from hysense.runtime.messages import AgentLog

    rng = np.random.default_rng(7)
    c = Coordinator(budget_scenario(n_targets=6, budget=1e6), incarnation=1)
    for r in range(2):
        c.on_robot_joined(r, 1)
    seq = [0, 0]
    sent: list[Measurement] = []
    for k in range(60):
        for r in range(2):
            ms = []
            for _ in range(int(rng.integers(0, 3))):
                sensor = str(rng.choice(["wide", "accurate"]))
                ms.append(Measurement(id=(r, seq[r]), robot=r, target=int(rng.integers(0, 8)), sensor=sensor,  # type: ignore[arg-type]
                                      z=int(rng.integers(3)), condition=int(rng.integers(2)), k=k, t=0.1 * k))
                seq[r] += 1
            if sent and rng.random() < 0.3:
                ms.append(sent[int(rng.integers(len(sent)))])  # a duplicate: fused once
            sent.extend(ms)
            c.on_report(report(r, k, 0.1 * k, tuple(ms)))
        if k == 30:
            c.on_log(AgentLog(robot=0, incarnation=1, measurements=[m for m in sent if m.robot == 0], obstacles=[],
                              targets=[]))
        c.make_plan(k)
    last: dict[int, tuple[int, float, float]] = {}
    for row in c.state(59).curve:
        for ch in row.changes:
            last[ch.target] = (ch.map_class, ch.top, ch.entropy)
    assert set(last) == set(c.reg.targets)  # the 6 known and the 2 that readings named
    for j, rec in c.reg.targets.items():
        b = rec.belief.belief
        assert last[j][:2] == (int(np.argmax(b)), float(b.max())), j


def test_stop_reason_of_every_rule() -> None:
    from hysense.coordinator.mission import Progress, stop_reason
    from hysense.runtime.sections import MissionCfg

    def p(t: float = 1.0, d: float = 5.0, c: int = 0, m: int = 0, n: int = 4, known: bool = True) -> Progress:
        return Progress(t, d, c, m, n, known)

    measured, classified = MissionCfg(stop="measured"), MissionCfg(stop="classified")
    assert stop_reason(measured, 3, 900.0, p(m=3, c=0)) == "goal"
    assert stop_reason(measured, 3, 900.0, p(m=2, c=4)) is None  # the paper's rule counts measured targets
    assert stop_reason(classified, 3, 900.0, p(m=4, c=2)) is None
    assert stop_reason(classified, 3, 900.0, p(c=3)) == "goal"
    assert stop_reason(classified, 3, 900.0, p(t=900.0)) == "time_limit"
    dist = MissionCfg(stop="budget", budget=50.0)
    assert stop_reason(dist, 3, 900.0, p(d=49.99, c=3)) is None  # the goal is not read by a budget mission
    assert stop_reason(dist, 3, 900.0, p(d=50.0)) == "budget"
    assert stop_reason(dist, 3, 900.0, p(c=4, n=4)) == "goal"  # every target classified ...
    assert stop_reason(dist, 3, 900.0, p(c=4, n=4, known=False)) is None  # ... unless more may be found
    assert stop_reason(dist, 3, 900.0, p(c=0, n=0)) is None
    assert stop_reason(dist, 3, 900.0, p(t=900.0)) == "time_limit"  # the budget was never spent: a failure
    both = MissionCfg(stop="budget", budget=50.0, budget_time=30.0)
    assert stop_reason(both, 3, 900.0, p(t=30.0 - 1e-12)) == "budget"  # k·dt rounding
    assert stop_reason(both, 3, 900.0, p(t=29.9, d=20.0)) is None

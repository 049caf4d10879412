"""The pure Coordinator: registry states, recovery from logs, gaps, liveness, plans, termination."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hysense.coordinator.core import Coordinator
from hysense.coordinator.fusion import fuse_all
from hysense.coordinator.registry import Registry, TargetStatus
from hysense.runtime.messages import AgentLog, CoordState, Measurement, ObstacleInfo, Report, TargetInfo
from hysense.runtime.scenario import Scenario, load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(PAPER, seed=0).public()


def with_cfg(sc: Scenario, **kw: object) -> Scenario:
    coord = {k: v for k, v in kw.items() if k in {f.name for f in dataclasses.fields(sc.coordinator)}}
    out = dataclasses.replace(sc, coordinator=dataclasses.replace(sc.coordinator, **coord))
    if "policy" in kw:
        out = dataclasses.replace(out, mission=dataclasses.replace(sc.mission, policy=kw["policy"]))
    if "prior_none" in kw:
        out = dataclasses.replace(out, targets=())
    return out


def report(robot: int, k: int, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), inc: int = 1,
           ms: tuple[Measurement, ...] = (), targets: tuple[TargetInfo, ...] = (),
           obstacles: tuple[ObstacleInfo, ...] = (), distance: float = 0.0, mode: str = "explore") -> Report:
    return Report(k=k, robot=robot, incarnation=inc, pose=pose, vel=(0.0, 0.0), mode=mode,  # type: ignore[arg-type]
                  distance=distance, new_obstacles=list(obstacles), new_targets=list(targets),
                  measurements=list(ms))


def meas(robot: int, seq: int, target: int, z: int, sensor: str = "accurate", cond: int = 0) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor, z=z,  # type: ignore[arg-type]
                       condition=cond, k=seq, t=seq * 0.1)


def tinfo(tid: int, x: float, y: float) -> TargetInfo:
    return TargetInfo(tid, [(x - 0.5, y - 0.5), (x + 0.5, y - 0.5), (x + 0.5, y + 0.5), (x - 0.5, y + 0.5)],
                      (0.0, 1.0))


def random_stream(rng: np.random.Generator, n_robots: int, n: int, targets: list[int]) -> list[Measurement]:
    seqs = [0] * n_robots
    out = []
    for _ in range(n):
        r = int(rng.integers(n_robots))
        out.append(meas(r, seqs[r], int(rng.choice(targets)), int(rng.integers(3)),
                        str(rng.choice(["wide", "accurate"])), int(rng.integers(2))))
        seqs[r] += 1
    return out


def test_registry_states_move_undetected_detected_measured_classified(scenario: Scenario) -> None:
    reg = Registry.from_scenario(scenario)
    assert reg.status(4) == TargetStatus.UNDETECTED
    reg.add(targets=[tinfo(4, 38, 20)])
    assert reg.status(4) == TargetStatus.DETECTED
    reg.add(measurements=[meas(0, 0, 4, 1)])
    assert reg.status(4) == TargetStatus.MEASURED
    res = reg.add(measurements=[meas(0, i, 4, 1) for i in range(1, 4)], k=30)
    assert reg.status(4) == TargetStatus.CLASSIFIED and res.newly_classified == (4,)
    assert reg.targets[4].classified_at == 30
    # a wide measurement alone is a sighting
    reg.add(measurements=[meas(1, 0, 5, 0, "wide")])
    assert reg.status(5) == TargetStatus.DETECTED


def test_measurement_of_an_unknown_target_is_fused_and_waits_for_geometry(scenario: Scenario) -> None:
    c = Coordinator(with_cfg(scenario, prior_none=True), incarnation=1)
    c.on_robot_joined(0, 1)
    c.on_report(report(0, 0, ms=(meas(0, 0, 42, 2),)))
    assert 42 in c.reg.targets and c.reg.targets[42].belief.n == 1
    plan = c.make_plan(0)
    assert plan.targets == [] and plan.assignments == {0: []}
    c.on_report(report(0, 1, targets=(tinfo(42, 10, 10),)))
    plan = c.make_plan(1)
    assert [t.id for t in plan.targets] == [42] and plan.assignments == {0: [42]}
    assert plan.targets[0].belief[2] > 0.8  # the early measurement counts


def test_recovery_from_logs_equals_incremental_fusion(scenario: Scenario) -> None:
    rng = np.random.default_rng(0)
    stream = random_stream(rng, 3, 120, [0, 3, 5, 7, 11, 30])  # 30: not known a priori
    inc = Coordinator(scenario, incarnation=1)
    for r in range(3):
        inc.on_robot_joined(r, 1)
    logs: dict[int, list[Measurement]] = {0: [], 1: [], 2: []}
    for k, m in enumerate(stream):
        dup = (stream[int(rng.integers(k + 1))],) if rng.random() < 0.3 else ()  # re-sent measurements
        inc.on_report(report(m.robot, k, ms=(m, *dup)))
        logs[m.robot].append(m)
        inc.make_plan(k)
    inc.on_report(report(0, 200, targets=(tinfo(30, 25, 40),)))
    fresh = Coordinator(scenario, incarnation=2)
    for r in range(3):
        n = fresh.on_log(AgentLog(robot=r, incarnation=1, measurements=logs[r], obstacles=[],
                                  targets=[tinfo(30, 25, 40)] if r == 0 else []), recovery=True)
        assert n == len(logs[r])
    a, b = inc.state(200), fresh.state(0)
    assert a.fused == b.fused and len(a.fused) == len(stream)
    assert set(a.beliefs) == set(b.beliefs)
    for j in a.beliefs:
        np.testing.assert_allclose(a.beliefs[j], b.beliefs[j], rtol=0, atol=1e-12)
    assert a.classified == b.classified
    assert a.refusion_error < 1e-12 and b.refusion_error < 1e-12
    assert b.recovered_from == len(stream) and a.recovered_from == 0
    ref = fuse_all(inc.model, stream)
    for j, bel in ref.items():
        np.testing.assert_allclose(a.beliefs[j], bel.belief, atol=1e-12)
    # a second pull of the same logs changes nothing
    assert fresh.on_log(AgentLog(robot=0, incarnation=1, measurements=logs[0], obstacles=[], targets=[])) == 0
    CoordState.decode(a.encode())  # the state message is valid on the wire


def test_a_gap_in_k_asks_for_the_agents_log(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=1)
    assert not c.on_report(report(0, 5))
    assert not c.on_report(report(0, 6))
    assert c.on_report(report(0, 9))  # 7 and 8 lost
    assert not c.on_report(report(0, 9))  # a duplicate is not a gap
    assert not c.on_report(report(0, 0, inc=2))  # a restarted agent starts over: not a gap
    assert c.restarts_seen == 1


def test_lost_robot_targets_go_to_the_others(scenario: Scenario) -> None:
    for rule in ("paper", "hungarian"):
        # room for every target, and every trip worth its cost (small β): whatever robot 1 held must
        # end up with robot 0 or 2
        c = Coordinator(with_cfg(scenario, assignment=rule, max_per_robot=12, beta=0.01), incarnation=1)
        poses = {0: (4.0, 2.0, 0.0), 1: (45.0, 6.0, 0.0), 2: (25.0, 30.0, 0.0)}
        for r, p in poses.items():
            c.on_robot_joined(r, 1)
            c.on_report(report(r, 0, p))
        plan = c.make_plan(0)
        held_by_1 = set(plan.assignments[1])
        assert 0 in plan.assignments[0] and 3 in held_by_1  # nearest targets
        c.on_robot_lost(1)
        plan = c.make_plan(1)  # within one tick
        assert 1 not in plan.assignments
        held = {t for ts in plan.assignments.values() for t in ts}
        assert held_by_1 <= held
        # robot 2 drives next to robot 1's old target: at the next event, it is robot 2's
        c.on_report(report(2, 1, (44.0, 5.0, 0.0), ms=(meas(2, 0, 6, 1, "wide"),)))
        plan = c.make_plan(2)
        assert 3 in plan.assignments[2], rule
        # robot 1 comes back (a new incarnation): it gets work again
        c.on_robot_joined(1, 2)
        c.on_report(report(1, 3, (45.0, 6.0, 0.0), inc=2))
        plan = c.make_plan(3)
        assert plan.assignments[1]
        # a stale token of an older incarnation vanishing does not remove the live one
        c.on_robot_lost(1, incarnation=1)
        assert 1 in c.make_plan(4).assignments


def test_plan_version_bumps_only_on_change(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=7)
    c.on_robot_joined(0, 1)
    c.on_report(report(0, 0, (10.0, 10.0, 0.0)))
    p0 = c.make_plan(0)
    p1 = c.make_plan(1)
    assert p1.version == p0.version and p1.k == 1 and p1.incarnation == 7
    c.on_report(report(0, 1, (10.0, 10.0, 0.0), ms=(meas(0, 0, 1, 1),)))
    p2 = c.make_plan(2)
    assert p2.version == p0.version + 1
    assert len(p2.targets) == 12 and p2.goal == 6
    t1 = next(t for t in p2.targets if t.id == 1)
    assert t1.condition == 0 and t1.value < next(t for t in p2.targets if t.id == 2).value
    assert p2.robot_modes == {0: "explore"}


def test_known_map_grows_with_detections_and_keeps_prior(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=1)
    km = c.known_map()
    assert km.version == 11 and [o.id for o in km.obstacles] == list(range(11))
    new = ObstacleInfo(40, [(1.0, 1.0), (2.0, 1.0), (2.0, 2.0)])
    c.on_report(report(0, 0, obstacles=(new, km.obstacles[0])))
    km2 = c.known_map()
    assert km2.version == 12 and km2.obstacles[-1] == new
    c.on_report(report(0, 1, obstacles=(new,)))
    assert c.known_map().version == 12


def test_done_at_goal_and_at_time_limit(scenario: Scenario) -> None:
    c = Coordinator(with_cfg(scenario, goal=2), incarnation=1)
    assert c.done(10) is None
    c.on_report(report(0, 10, ms=tuple(meas(0, i, 0, 0) for i in range(3))))
    assert c.done(11) is None
    c.on_report(report(0, 11, ms=tuple(meas(0, 10 + i, 1, 2) for i in range(3))))
    d = c.done(12)
    assert d is not None and d.reason == "goal" and d.classified == 2 and d.k == 12
    assert c.done(500) is d
    c2 = Coordinator(scenario, incarnation=1)
    limit_k = int(round(scenario.world.time_limit / scenario.world.dt))
    assert c2.done(limit_k - 1) is None
    d2 = c2.done(limit_k)
    assert d2 is not None and d2.reason == "time_limit"


def test_measurements_taken_after_done_are_not_fused(scenario: Scenario) -> None:
    """The world steps past Done's k before Done reaches it: a measurement of a later tick must not
    change the mission's end (here: turn the classified target back into an unclassified one)."""
    c = Coordinator(with_cfg(scenario, goal=1), incarnation=1)
    c.on_report(report(0, 5, ms=tuple(meas(0, i, 0, 0) for i in range(3))))
    d = c.done(5)
    assert d is not None and d.reason == "goal" and c.state(5).classified == [0]
    before = c.reg.belief(0).copy()
    contrary = tuple(meas(1, 6 + i, 0, 2) for i in range(3))  # k = 6, 7, 8 > Done's 5
    c.on_report(report(1, 6, ms=contrary))
    c.on_log(AgentLog(robot=1, incarnation=1, measurements=list(contrary), targets=[], obstacles=[]))
    late = meas(2, 4, 0, 0)  # taken at k = 4, before Done, arriving after it: fused
    c.on_report(report(2, 4, ms=(late,)))
    st = c.state(12)
    assert c.after_done == {m.id for m in contrary}
    assert set(map(tuple, st.fused)) == {(0, 0), (0, 1), (0, 2), (2, 4)}
    assert st.classified == [0] and int(np.argmax(c.reg.belief(0))) == 0
    assert c.reg.belief(0)[0] > before[0]  # the late one was fused
    # without Done the same contrary measurements do unclassify it: the cut is what keeps it
    c2 = Coordinator(with_cfg(scenario, goal=1), incarnation=1)
    c2.on_report(report(0, 5, ms=tuple(meas(0, i, 0, 0) for i in range(3))))
    c2.on_report(report(1, 6, ms=contrary))
    assert c2.state(12).classified == []


def test_a_catching_up_coordinator_ends_the_mission_at_the_newest_tick_it_knows(scenario: Scenario) -> None:
    """A restarted coordinator steps from the earliest report it holds while the world is far ahead,
    and the logs it recovered from hold measurements of later ticks: Done's k is the newest of
    them, so what was fused is the mission's, and the world's truth is taken there too."""
    c = Coordinator(with_cfg(scenario, goal=1), incarnation=2)
    c.on_log(AgentLog(robot=0, incarnation=1, measurements=[meas(0, 30 + i, 0, 0) for i in range(3)],
                      obstacles=[], targets=[]), recovery=True)  # taken at k = 30, 31, 32
    c.on_report(report(1, 20))  # a queued report of tick 20
    c.make_plan(10)
    d = c.done(10)  # the goal is reached while stepping through tick 10
    assert d is not None and d.k == 32 and abs(d.t - 32 * scenario.world.dt) < 1e-9
    c.on_report(report(1, 21, ms=(meas(1, 31, 0, 0),)))  # taken at 31 <= 32: fused
    c.on_report(report(1, 33, ms=(meas(1, 33, 0, 2),)))  # taken after the end: left out
    assert (1, 31) in c.reg.measurements and (1, 33) not in c.reg.measurements and c.after_done == {(1, 33)}


def test_status_counts_and_distance_across_agent_restart(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=1)
    c.on_report(report(0, 0, distance=0.0))
    c.on_report(report(0, 1, distance=5.0, ms=(meas(0, 0, 2, 0, "wide"),)))
    c.on_report(report(0, 2, distance=7.0, targets=(tinfo(2, 28, 8),)))
    c.on_report(report(0, 0, inc=2, distance=1.0))  # restarted agent, odometry from 0
    c.on_report(report(1, 2, distance=3.0, ms=(meas(1, 0, 2, 0),)))
    s = c.status(2)
    assert s.distance == pytest.approx(11.0)
    assert (s.measurements_wide, s.measurements_accurate) == (1, 1) and s.detected == 1
    # wide z=0 and accurate z=0 (good conditions): b(clutter) = 0.46 / 0.475 ≥ τ, classified
    assert c.reg.classified() == [2]
    assert c.classified_per_metre() == pytest.approx(1 / 11)


def test_lawnmower_assigns_nothing_but_fuses(scenario: Scenario) -> None:
    c = Coordinator(with_cfg(scenario, policy="lawnmower"), incarnation=1)
    c.on_robot_joined(0, 1)
    c.on_report(report(0, 0, ms=tuple(meas(0, i, 3, 1) for i in range(3))))
    p = c.make_plan(0)
    assert p.assignments == {0: []} and p.classified == 1


def test_random_and_greedy_policies_assign_one_target_each(scenario: Scenario) -> None:
    for policy in ("random", "greedy-nearest"):
        c = Coordinator(with_cfg(scenario, policy=policy), incarnation=1)
        for r, p in enumerate([(4.0, 2.0, 0.0), (45.0, 6.0, 0.0)]):
            c.on_robot_joined(r, 1)
            c.on_report(report(r, 0, p))
        plan = c.make_plan(0)
        assert all(len(ts) == 1 for ts in plan.assignments.values())
        if policy == "greedy-nearest":
            assert plan.assignments == {0: [0], 1: [3]}
        again = Coordinator(with_cfg(scenario, policy=policy), incarnation=9)
        for r, p in enumerate([(4.0, 2.0, 0.0), (45.0, 6.0, 0.0)]):
            again.on_robot_joined(r, 1)
            again.on_report(report(r, 0, p))
        assert again.make_plan(0).assignments == plan.assignments  # seeded by the scenario


def test_registry_rejects_measurements_that_do_not_fit_the_model(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=1)
    c.on_report(report(0, 0, ms=(meas(0, 0, 1, 5), meas(0, 1, 1, 0, cond=4), meas(0, 2, 1, 1))))
    assert c.reg.rejected == 2 and c.reg.fused_ids() == [(0, 2)]
    assert any(e.level == "warn" for e in c.drain_events())


def test_a_late_report_of_a_lost_robot_does_not_revive_it(scenario: Scenario) -> None:
    c = Coordinator(scenario, incarnation=1)
    c.on_robot_joined(0, 3)
    c.on_report(report(0, 0, (4.0, 2.0, 0.0), inc=3))
    c.on_robot_lost(0, incarnation=3)
    c.on_report(report(0, 1, (4.0, 2.0, 0.0), inc=3, ms=(meas(0, 0, 0, 0),)))  # delayed on the way
    assert c.make_plan(1).assignments == {}
    assert c.reg.fused_ids() == [(0, 0)]  # its measurement still counts
    c.on_robot_joined(0, 4)
    assert c.make_plan(2).assignments[0]


def test_reports_of_a_tick_merge_the_same_whatever_their_order_of_arrival(scenario: Scenario) -> None:
    """The node merges the reports its join holds in (k, robot) order (``Intake.merge(join.drain())``):
    the registry and the log-likelihood sums (floating-point addition does not associate) are
    bit-for-bit the same for every arrival order."""
    import itertools

    from hysense.coordinator.recovery import Intake
    from hysense.runtime.join import Join
    from hysense.runtime.lockstep import Peers

    tids = [t.id for t in scenario.targets][:2]
    reps = []
    for r in range(3):
        ms = tuple(meas(r, s, tids[s % 2], (r + s) % 3, "accurate" if s % 2 else "wide", cond=r % 2)
                   for s in range(4))
        reps.append(report(r, 5, ms=ms, targets=(tinfo(900 + r, 2.0 + r, 3.0),),
                           obstacles=(ObstacleInfo(700 + r, [(1.0 + r, 1.0), (1.5 + r, 1.0), (1.5 + r, 1.5)]),)))

    def merged(order: tuple[int, ...]) -> Coordinator:
        core = Coordinator(scenario, incarnation=1)
        join: Join[int, Report] = Join(lambda: range(3), 0.0, held=True)
        for i in order:
            join.offer(reps[i].k, reps[i].robot, reps[i])
        Intake(core, Peers(), lambda r: []).merge(join.drain())
        return core

    cores = {order: merged(order) for order in itertools.permutations(range(3))}
    ref = cores[(0, 1, 2)]
    for order, c in cores.items():
        for tid, rec in ref.reg.targets.items():
            assert c.reg.targets[tid].belief.log_lik.tobytes() == rec.belief.log_lik.tobytes(), (order, tid)
        assert list(c.reg.targets) == list(ref.reg.targets), order
        assert c.known_map() == ref.known_map(), order
        assert c.make_plan(5) == ref.make_plan(5), order

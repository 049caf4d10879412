"""The pure agent core: which plan is newer, when a tick waits for its plan, and what one tick
decides and reports (driven by the real WorldSim and Coordinator, in this process)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.agents.core import AgentCore, in_step, newer_plan
from hysense.agents.log import MeasurementLog
from hysense.coordinator.core import Coordinator
from hysense.runtime.messages import Plan
from hysense.runtime.scenario import Scenario, load_scenario
from hysense.world.sim import WorldSim

SCEN = Path(__file__).resolve().parents[1] / "scenarios"


def plan(k: int, inc: int = 0, obstacles_version: int = 0, coverage_version: int = 0,
         assignments: dict[int, list[int]] | None = None) -> Plan:
    return Plan(k=k, version=0, incarnation=inc, assignments=assignments or {}, targets=[],
                obstacles_version=obstacles_version, robot_modes={}, classified=0, goal=1,
                coverage_version=coverage_version)


def test_newer_plan_is_the_newest_of_an_incarnation_or_any_of_another() -> None:
    assert newer_plan(None, plan(0))
    assert newer_plan(plan(3), plan(4)) and newer_plan(plan(3), plan(3))
    assert not newer_plan(plan(4), plan(3))
    assert newer_plan(plan(40, inc=1), plan(0, inc=2))  # a restarted coordinator starts k afresh
    assert newer_plan(plan(0, inc=2), plan(40, inc=1))  # (another incarnation: taken either way)


def test_in_step_needs_a_live_coordinator_with_fresh_plans_and_never_at_tick_0() -> None:
    assert not in_step(0, None, True)
    assert in_step(1, None, True) and not in_step(1, None, False)
    assert in_step(10, plan(8), True) and in_step(10, plan(9), True)
    assert not in_step(10, plan(7), True)  # stale: a coordinator catching up is not waited for


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(SCEN / "paper.toml", seed=0, overrides=["robots.count=3"])


def drive(sc: Scenario, ticks: int, plans: bool) -> tuple[list[list[tuple[float, float]]], list[AgentCore], list]:
    """``ticks`` lockstep ticks of a world and three cores (and a coordinator when ``plans``):
    each tick's commands, the cores, and every report."""
    sim = WorldSim(sc)
    coord = Coordinator(sc) if plans else None
    cores = [AgentCore(sc.public(), r) for r in range(sc.robots.count)]
    if coord is not None:
        for r in range(sc.robots.count):
            coord.on_robot_joined(r, 0)
    last: Plan | None = None
    cmds_by_k, reports = [], []
    for _ in range(ticks):
        obs = sim.sense()
        cmds, reps = {}, []
        for o in obs:
            cmd = cores[o.robot].act(o, last)
            cmds[o.robot] = (cmd.v, cmd.w)
            reps.append(cores[o.robot].report())
        sim.step(cmds)
        reports += reps
        cmds_by_k.append([cmds[r] for r in sorted(cmds)])
        if coord is not None:
            for rep in reps:
                coord.on_report(rep)
            last = coord.make_plan(sim.k - 1)
    return cmds_by_k, cores, reports


def test_the_same_inputs_give_the_same_commands(paper: Scenario) -> None:
    a, _, _ = drive(paper, 30, plans=True)
    b, _, _ = drive(paper, 30, plans=True)
    assert a == b
    assert any(v != 0.0 for tick in a for v, _ in tick)  # (the robots move)


def test_a_plan_that_assigns_targets_makes_the_robot_exploit(paper: Scenario) -> None:
    _, alone, _ = drive(paper, 30, plans=False)
    _, planned, _ = drive(paper, 30, plans=True)
    assert all(c.last_decision.mode == "explore" for c in alone)  # no plan: nothing assigned
    assert any(c.last_decision.mode == "exploit" for c in planned)  # the paper's targets are known


def test_reports_carry_each_detection_once_and_the_distance_travelled(paper: Scenario) -> None:
    sc = load_scenario(SCEN / "paper.toml", seed=0, overrides=["robots.count=3", 'prior.obstacles="none"'])
    _, cores, reports = drive(sc, 60, plans=True)
    for r, core in enumerate(cores):
        mine = [rep for rep in reports if rep.robot == r]
        ids = [o.id for rep in mine for o in rep.new_obstacles]
        assert ids and len(ids) == len(set(ids))  # each obstacle it found reported once
        assert set(ids) == core.reported_obstacles == set(core.mlog.obstacles)
        assert mine[-1].distance == pytest.approx(core.distance) and core.distance > 0
        assert [rep.k for rep in mine] == list(range(60))


def test_measurements_are_logged_before_the_command_returns(paper: Scenario, tmp_path: Path) -> None:
    sim = WorldSim(paper)
    core = AgentCore(paper.public(), 0, mlog=MeasurementLog(0, tmp_path / "agent-0.msgpack"))
    seen = 0
    for _ in range(80):
        o = sim.sense([0])[0]
        cmd = core.act(o, None)
        assert {m.id for m in o.measurements} <= set(core.mlog.measurements)  # before the report
        rep = core.report()
        assert cmd.k == rep.k == o.k
        assert [m.id for m in rep.measurements] == [m.id for m in o.measurements]
        seen += len(o.measurements)
        sim.step({0: (cmd.v, cmd.w)})
    assert seen and len(core.mlog) == seen
    reloaded = MeasurementLog(0, tmp_path / "agent-0.msgpack")  # the file holds what the log holds
    assert set(reloaded.measurements) == set(core.mlog.measurements)
    with pytest.raises(RuntimeError):
        core.report()  # one report per act

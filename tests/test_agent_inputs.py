"""What an agent holds from its coordinator (agents/inputs.py), driven by direct calls: the newest
plan, the maps handed to one tick once, the coverage grid, when a tick may go ahead, what a request
for a message not sent yet makes the agent fetch, and which coordinator incarnation gets the log
again. No bus, no processes."""

from __future__ import annotations

import logging
from pathlib import Path

import msgspec
import pytest

from hysense.agents.core import AgentCore
from hysense.agents.inputs import CoordInputs, ShellStats, to_fetch
from hysense.coordinator.core import Coordinator
from hysense.runtime.messages import Coverage, KnownMap, ObstacleInfo, Plan
from hysense.runtime.scenario import Scenario, load_scenario
from hysense.world.sim import WorldSim

SCEN = Path(__file__).resolve().parents[1] / "scenarios"


def plan(k: int, inc: int = 0, obstacles_version: int = 0, known_map: KnownMap | None = None,
         coverage: Coverage | None = None) -> Plan:
    return Plan(k=k, version=0, incarnation=inc, assignments={}, targets=[], obstacles_version=obstacles_version,
                robot_modes={}, classified=0, goal=1, known_map=known_map, coverage=coverage)


def kmap(version: int, *ids: int) -> KnownMap:
    return KnownMap(version=version, obstacles=[ObstacleInfo(i, [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]) for i in ids])


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(SCEN / "paper.toml", seed=0, overrides=["robots.count=3"])


@pytest.fixture(scope="module")
def grid(paper: Scenario) -> Coverage:
    return Coordinator(paper.public()).coverage_message(0)


class Live:
    """Whether a coordinator holds a token, as the test says."""

    def __init__(self, live: bool = True):
        self.live = live

    def __call__(self) -> bool:
        return self.live


def test_the_newest_plan_is_kept_and_each_map_goes_to_one_tick() -> None:
    ins = CoordInputs(Live())
    assert ins.take().plan is None and ins.take().maps == ()
    ins.on_plan(plan(3, obstacles_version=1, known_map=kmap(1, 7)))
    ins.on_plan(plan(2))  # an older plan (a fetched straggler) does not replace the newer
    ins.on_latched(kmap(1, 7))
    got = ins.take()
    assert got.plan is not None and got.plan.k == 3
    assert [m.version for m in got.maps] == [1, 1]  # the plan's map and the latched one: adding is idempotent
    again = ins.take()
    assert again.plan is got.plan and again.maps == ()  # a map goes to one tick only
    ins.on_plan(plan(0, inc=1))  # a restarted coordinator starts k afresh: its plan is taken
    assert ins.plan is not None and (ins.plan.incarnation, ins.plan.k) == (1, 0)


def test_a_plan_naming_a_map_never_received_leaves_the_agent_behind_until_a_map_comes() -> None:
    ins = CoordInputs(Live())
    ins.on_plan(plan(0, obstacles_version=2, known_map=kmap(2)))
    assert not ins.behind and ins.missing_map() is None and ins.ready(1)
    ins.on_plan(plan(1, obstacles_version=3))  # map 3 was in a plan lost for good
    assert ins.behind and ins.missing_map() == 3
    assert not ins.ready(2)  # Plan 1 is in, its map is not
    ins.on_plan(plan(2, obstacles_version=3))  # a later plan naming it, without it (unchanged since)
    assert ins.missing_map() == 3
    ins.on_latched(kmap(3, 1))  # the answer of coord/map
    assert not ins.behind and ins.ready(3)
    assert [m.version for m in ins.take().maps] == [2, 3]


def test_a_tick_waits_for_plan_k_minus_1_only_from_a_live_coordinator_in_step() -> None:
    live = Live(False)
    alone = CoordInputs(live, timeout=0.05)
    # no token seen yet: a coordinator is presumed (the world ticks only once it sees one) ...
    assert not alone.ready(5)
    assert not alone.wait(5) and alone.plans.timeouts == 1  # ... until a wait for its plan times out
    assert alone.ready(6) and alone.wait(6)  # then: no coordinator, nothing to wait for
    ins = CoordInputs(live, timeout=0.05)
    live.live = True
    assert ins.ready(0)  # Observation 0 has no plan
    assert not ins.ready(1)  # Plan 0 is owed
    assert not ins.wait(1) and ins.plans.timeouts == 1  # it did not come within the timeout
    ins.on_plan(plan(0, known_map=kmap(0)))  # (a first plan carries the whole map)
    assert ins.ready(1) and ins.wait(1)
    assert not ins.ready(2)
    ins.on_plan(plan(1))
    assert ins.ready(2)
    assert ins.ready(4)  # the newest plan is 1: a coordinator that far behind is not waited for
    live.live = False
    assert ins.ready(3)  # gone: the tick goes ahead on the last plan


def test_a_coordinator_whose_token_is_not_seen_yet_is_still_waited_for_and_one_seen_to_go_is_not() -> None:
    """Under load this process's liveliness handler can run after the world saw the coordinator's
    token and ticked: Observation 1 still waits for Plan 0, and acting on it as soon as Plan 0 comes
    keeps the run on its one trajectory. Once a coordinator was seen, only a live one is waited for."""
    live = Live(False)
    ins = CoordInputs(live, timeout=30.0)
    assert not ins.ready(1)
    ins.on_plan(plan(0, known_map=kmap(0)))
    assert ins.ready(1) and ins.wait(1) and ins.plans.timeouts == 0
    ins.coordinator_appeared(1)  # its token, seen at last, then gone (killed): not waited for
    assert ins.ready(3) and ins.wait(3) and ins.plans.timeouts == 0


def test_coverage_from_plans_and_from_the_latched_grid(grid: Coverage) -> None:
    ins = CoordInputs(Live())
    assert ins.take().coverage is None
    ins.on_latched(grid)
    first = ins.take().coverage
    assert first is not None and first.version == grid.version
    ins.on_latched(grid)  # the same version again from coord/coverage: kept as it is
    assert ins.take().coverage is first
    ins.on_plan(plan(0, coverage=grid))  # a plan's grid of the same version replaces it
    same = ins.take().coverage
    assert same is not None and same is not first and same.version == grid.version
    newer = msgspec.structs.replace(grid, version=grid.version + 1)
    ins.on_latched(newer)
    got = ins.take().coverage
    assert got is not None and got.version == grid.version + 1
    ins.on_plan(plan(1, coverage=grid))  # an older grid never replaces a newer one
    assert ins.take().coverage is got


def test_to_fetch_asks_for_what_is_missing_from_its_own_sender() -> None:
    assert to_fetch(5, 4, True, False) == "obs"  # Observation 5 has not come: from the world
    assert to_fetch(5, 4, False, True) == "obs"
    assert to_fetch(5, 5, True, False) == "plan"  # it came and waits for Plan 4: from the coordinator
    assert to_fetch(5, 5, True, True) is None  # both here: acting on it
    assert to_fetch(5, 5, False, False) is None  # no plan owed
    assert to_fetch(5, 6, True, False) is None  # already past 5
    ins = CoordInputs(Live())
    assert ins.to_fetch(3, 3) == "plan"
    ins.on_plan(plan(2, known_map=kmap(0)))
    assert ins.to_fetch(3, 3) is None and ins.to_fetch(4, 3) == "obs"


def test_each_coordinator_incarnation_is_new_once() -> None:
    ins = CoordInputs(Live())
    assert ins.coordinator_appeared(7) is True  # the first one seen
    assert ins.coordinator_appeared(7) is None  # its token seen again
    assert ins.coordinator_appeared(9) is False  # a restarted coordinator
    assert ins.coordinators == {7, 9}


def _reports_after(paper: Scenario, ticks: int, first: bool | None) -> tuple[int, int]:
    """Drive robot 0's core ``ticks`` ticks, tell it a coordinator appeared (``first``; None: not at
    all), act once more: (measurements logged before, measurements in that last report)."""
    sim = WorldSim(paper)
    core = AgentCore(paper.public(), 0)
    for _ in range(ticks):
        o = sim.sense([0])[0]
        cmd = core.act(o, None)
        core.report()
        sim.step({0: (cmd.v, cmd.w)})
    logged = len(core.mlog)
    if first is not None:
        core.coordinator_appeared(first)
    core.act(sim.sense([0])[0], None)
    return logged, len(core.report().measurements)


def test_a_new_coordinator_is_re_sent_the_log_unless_it_is_the_first_and_the_log_is_empty(
        paper: Scenario, caplog: pytest.LogCaptureFixture) -> None:
    logged, fresh = _reports_after(paper, 80, None)
    assert logged > fresh  # (the robot measured on the way: the log holds more than one tick's)
    assert _reports_after(paper, 80, False)[1] >= logged  # a restarted coordinator: all of it again
    assert _reports_after(paper, 80, True)[1] >= logged  # the first one, but this agent has a log
    with caplog.at_level(logging.INFO, logger="hysense.agent"):
        _reports_after(paper, 0, True)  # an empty log and the first coordinator: nothing to re-send
        assert not [r for r in caplog.records if "re-reporting" in r.getMessage()]
        _reports_after(paper, 0, False)
        assert [r for r in caplog.records if "re-reporting" in r.getMessage()]


def test_shell_stats_line() -> None:
    st = ShellStats(t_act=0.5, t_viz=0.125, map_asks=2)
    assert st.line(100, 40, 3) == ("100 ticks: 5.00 ms per tick (25% of it Rerun logging), 40 tree updates, "
                                   "3 plan waits timed out, 2 maps asked for")


def test_an_agent_that_joins_after_tick_0_presumes_no_coordinator() -> None:
    """The world ticks 0 only once it sees every token, so an agent there from Observation 0 may
    presume a coordinator it has not seen yet; one restarted later cannot know one is there (it may
    be dead too, and not back): it waits only for a coordinator whose token it sees."""
    live = Live(False)
    late = CoordInputs(live, timeout=30.0)
    late.observed(140)
    late.observed(139)  # (a fetched older one changes nothing)
    assert late.ready(140) and late.wait(140) and late.plans.timeouts == 0
    live.live = True
    assert not late.ready(141)  # a coordinator it sees is waited for
    first = CoordInputs(Live(False), timeout=0.05)
    first.observed(0)
    assert not first.ready(1)  # there from tick 0: a coordinator is presumed

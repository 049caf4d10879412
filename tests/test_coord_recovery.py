"""coordinator/recovery.py on its own (no bus, no processes): whose log the coordinator reads and how
(joins, repairs, dead agents' files), what it merges, and a (re)start's recovery."""

from __future__ import annotations

import queue
from collections.abc import Sequence
from pathlib import Path

import pytest

from hysense.agents.log import MeasurementLog
from hysense.coordinator.core import Coordinator
from hysense.coordinator.recovery import Intake, Pulls, persisted_log
from hysense.runtime.agentlog import log_path
from hysense.runtime.lockstep import Peers
from hysense.runtime.messages import AgentLog, Measurement, Report
from hysense.runtime.scenario import Scenario, load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(PAPER, seed=0).public()


def meas(robot: int, seq: int, target: int = 0, z: int = 1) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor="accurate", z=z,
                       condition=0, k=seq, t=0.1 * seq)


def report(robot: int, k: int, inc: int = 1, ms: tuple[Measurement, ...] = ()) -> Report:
    return Report(k=k, robot=robot, incarnation=inc, pose=(5.0 + robot, 5.0, 0.0), vel=(0.0, 0.0), mode="explore",
                  distance=float(k), new_obstacles=[], new_targets=[], measurements=list(ms))


def agent_log(robot: int, inc: int, ms: Sequence[Measurement]) -> AgentLog:
    return AgentLog(robot=robot, incarnation=inc, measurements=list(ms), obstacles=[], targets=[])


class Agents:
    """The agents' side as the intake sees it: tokens (``Peers``) and the replies of their log queryables."""

    def __init__(self) -> None:
        self.peers: Peers[int] = Peers()
        self.logs: dict[int, list[AgentLog]] = {}
        self.asked: list[int] = []
        self.failing: set[int] = set()

    def token(self, rid: int, inc: int, alive: bool = True) -> tuple[int, int, bool]:
        self.peers.update(rid, inc, alive)
        return (rid, inc, alive)

    def query(self, rid: int) -> list[AgentLog]:
        self.asked.append(rid)
        if rid in self.failing:
            raise TimeoutError("no route")
        return self.logs.get(rid, [])


def intake_of(scenario: Scenario, agents: Agents, out: Path | None = None) -> Intake:
    return Intake(Coordinator(scenario, incarnation=1), agents.peers, agents.query, out)


def absorb(intake: Intake, events: Sequence[tuple[int, int, bool]], reports: Sequence[Report] = ()) -> Pulls:
    q: queue.SimpleQueue[tuple[int, int, bool]] = queue.SimpleQueue()
    for e in events:
        q.put(e)
    return intake.absorb(q, lambda: list(reports))


def test_a_new_agent_is_a_join_and_its_log_is_pulled_once(scenario: Scenario) -> None:
    agents = Agents()
    agents.logs[1] = [agent_log(1, 1, [meas(1, 0)])]
    intake = intake_of(scenario, agents)
    got = absorb(intake, [agents.token(1, 1), agents.token(0, 1)])
    assert got == Pulls(joins=(0, 1))  # sorted by robot, whatever order the tokens came in
    assert agents.asked == [0, 1]
    assert intake.core.reg.fused_ids() == [(1, 0)] and intake.core.recovered_from == 1
    assert intake.core.live_robots() == [0, 1]
    # nothing new: nothing is pulled again (robot 0 gave no reply: counted as asked for its incarnation)
    assert absorb(intake, []) == Pulls()
    assert intake.pulled == {0: 1, 1: 1}


def test_a_new_incarnation_is_a_join_and_rebuilds_from_its_log(scenario: Scenario) -> None:
    agents = Agents()
    intake = intake_of(scenario, agents)
    absorb(intake, [agents.token(2, 1)])
    agents.logs[2] = [agent_log(2, 2, [meas(2, 0), meas(2, 1)])]
    got = absorb(intake, [agents.token(2, 1, alive=False), agents.token(2, 2)])
    assert got.joins == (2,) and got.dead == ()  # its old token vanished, but it is live again: not dead
    assert intake.core.robots[2].incarnation == 2 and intake.core.recovered_from == 2


def test_an_incarnation_that_reported_before_its_token_is_pulled(scenario: Scenario) -> None:
    """Its first report made the core take its incarnation, so its token will not look new: the log
    of that incarnation, never pulled, is pulled at once, and not again when its token comes."""
    agents = Agents()
    intake = intake_of(scenario, agents)
    absorb(intake, [agents.token(0, 1)])
    agents.logs[0] = [agent_log(0, 2, [meas(0, 0)])]  # its next incarnation's
    assert absorb(intake, [], [report(0, 4, inc=2)]).joins == (0,)
    assert intake.pulled[0] == 2 and intake.core.reg.fused_ids() == [(0, 0)]
    assert absorb(intake, [agents.token(0, 2)]) == Pulls()


def test_a_gap_in_k_is_repaired_from_the_log_unless_the_agent_joins(scenario: Scenario) -> None:
    agents = Agents()
    intake = intake_of(scenario, agents)
    absorb(intake, [agents.token(0, 1), agents.token(1, 1)], [report(0, 0), report(1, 0)])
    agents.logs[0] = [agent_log(0, 1, [meas(0, 1)])]
    got = absorb(intake, [], [report(0, 3), report(1, 1)])  # robot 0's reports 1 and 2 were lost
    assert got == Pulls(repairs=(0,))
    assert intake.core.repaired == 1 and (0, 1) in intake.core.reg.fused_ids()
    # a gap and a new incarnation at once: rebuilt from its log (a join), not repaired twice
    got = absorb(intake, [agents.token(1, 2)], [report(1, 5, inc=1)])
    assert got == Pulls(joins=(1,))


def test_a_vanished_agent_is_read_from_its_file(scenario: Scenario, tmp_path: Path) -> None:
    """What a dead agent persisted and never reported is fused (its file, when it is on this host);
    a cut tail is dropped and counted."""
    mlog = MeasurementLog(3, log_path(tmp_path, 3))
    mlog.add([meas(3, 0), meas(3, 1)], incarnation=1, pose=(0, 1.0, 1.0, 0.0))
    mlog.close()
    whole = log_path(tmp_path, 3).read_bytes()
    log_path(tmp_path, 3).write_bytes(whole + agent_log(3, 1, [meas(3, 2)]).encode()[:-3])
    got = persisted_log(tmp_path, 3)
    assert got is not None and got.log is not None
    assert [m.id for m in got.log.measurements] == [(3, 0), (3, 1)] and got.cut_tail == got.dropped > 0
    assert persisted_log(tmp_path, 4) is None and persisted_log(None, 3) is None

    agents = Agents()
    intake = intake_of(scenario, agents, tmp_path)
    absorb(intake, [agents.token(3, 1)])
    got_pulls = absorb(intake, [agents.token(3, 1, alive=False)])
    assert got_pulls == Pulls(dead=(3,))
    assert intake.core.reg.fused_ids() == [(3, 0), (3, 1)]
    assert 3 not in intake.core.live_robots()


def test_a_dead_agents_file_is_not_read_once_it_is_back(scenario: Scenario, tmp_path: Path) -> None:
    log_path(tmp_path, 0).parent.mkdir(parents=True)
    log_path(tmp_path, 0).write_bytes(agent_log(0, 1, [meas(0, 0)]).encode())
    agents = Agents()
    intake = intake_of(scenario, agents, tmp_path)
    agents.token(0, 2)  # back (its log is pulled from it), though the intake has not seen the token yet
    assert intake.read_dead(0) == 0
    assert intake.core.reg.fused_ids() == []


def test_a_failed_query_is_asked_again_at_the_next_join(scenario: Scenario) -> None:
    agents = Agents()
    agents.failing.add(0)
    intake = intake_of(scenario, agents)
    assert absorb(intake, [agents.token(0, 1)]).joins == (0,)
    assert 0 not in intake.pulled  # (a failure is not an answer)
    agents.failing.clear()
    agents.logs[0] = [agent_log(0, 1, [meas(0, 0)]), agent_log(1, 1, [meas(1, 0)])]  # another robot's reply
    assert absorb(intake, []).joins == (0,)
    assert intake.core.reg.fused_ids() == [(0, 0)]  # only robot 0's own log is merged


def test_recover_pulls_the_live_reads_the_others_files_and_takes_the_live_as_joined(
        scenario: Scenario, tmp_path: Path) -> None:
    count = scenario.robots.count
    dead = count - 1
    log_path(tmp_path, dead).parent.mkdir(parents=True)
    log_path(tmp_path, dead).write_bytes(agent_log(dead, 1, [meas(dead, 0), meas(dead, 1)]).encode())
    agents = Agents()
    agents.token(0, 3)
    agents.logs[0] = [agent_log(0, 3, [meas(0, 0)])]
    intake = intake_of(scenario, agents, tmp_path)
    total, logs = intake.recover(count)
    assert (total, logs) == (3, 1)
    assert intake.core.robots[0].incarnation == 3 and intake.core.live_robots() == [0]
    assert intake.core.recovered_from == 3
    assert absorb(intake, []) == Pulls()  # its log was pulled: no join left over


def test_merge_takes_the_reports_in_the_order_given_and_remembers_gaps(scenario: Scenario) -> None:
    agents = Agents()
    intake = intake_of(scenario, agents)
    intake.merge([report(0, 0), report(0, 2)])
    assert intake.core.robots[0].last_k == 2
    assert intake.pulls().repairs == (0,)
    assert intake.pulls() == Pulls()  # forgotten once handed out

"""The coordinator process on a real bus: lockstep plans, recovery at start and after a kill, log repair
on a gap, a lost robot, Done, Status and the queryables. The world and the agents are played by
in-process Zenoh sessions of this test (one router on a free loopback port, a unique run id)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import AgentLog, CoordState, Done, KnownMap, Measurement, Plan, Report, Status, Tick
from tests.helpers import Children, kill, router, run_id, wait_until

REPO = Path(__file__).resolve().parents[1]
STEP_TIMEOUT = 3.0


def meas(robot: int, seq: int, target: int, z: int, sensor: str = "accurate") -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor, z=z,  # type: ignore[arg-type]
                       condition=0, k=seq, t=0.1 * seq)


class FakeAgent:
    """An agent's bus side: liveliness token, the log queryable, reports."""

    def __init__(self, ep: str, run: str, rid: int, inc: int = 1):
        self.run, self.rid, self.inc = run, rid, inc
        self.bus = Bus(BusConfig(run, connect=[ep]), "agent", str(rid), inc)
        self.log: list[Measurement] = []
        self.queries = 0
        self.bus.serve(keys.log(run, rid), self._serve)
        self.bus.declare_alive()

    def _serve(self) -> AgentLog:
        self.queries += 1
        return AgentLog(robot=self.rid, incarnation=self.inc, measurements=list(self.log), obstacles=[],
                        targets=[])

    def report(self, k: int, ms: tuple[Measurement, ...] = (), publish: bool = True,
               pose: tuple[float, float, float] = (5.0, 5.0, 0.0)) -> None:
        self.log.extend(ms)
        if publish:
            self.bus.put(keys.report(self.run, self.rid), Report(
                k=k, robot=self.rid, incarnation=self.inc, pose=pose, vel=(0.0, 0.0), mode="explore",
                distance=float(k), new_obstacles=[], new_targets=[], measurements=list(ms)))


class Listener:
    """The test's own session: plays the world (ticks) and collects plans, status and done."""

    def __init__(self, ep: str, run: str):
        self.run = run
        self.bus = Bus(BusConfig(run, connect=[ep]), "world", "0", 1)
        self.plans: dict[int, Plan] = {}
        self.status: list[Status] = []
        self.done: list[Done] = []
        self._cv = threading.Condition()
        self.bus.subscribe(keys.plan(run), Plan, self._on("plans"))
        self.bus.subscribe(keys.status(run), Status, self._on("status"))
        self.bus.subscribe(keys.done(run), Done, self._on("done"))
        self.bus.declare_alive()

    def _on(self, what: str):  # noqa: ANN202 - a handler factory
        def handler(key: str, msg: object) -> None:
            with self._cv:
                if what == "plans":
                    self.plans[msg.k] = msg  # type: ignore[attr-defined]
                else:
                    getattr(self, what).append(msg)
                self._cv.notify_all()
        return handler

    def tick(self, k: int, live: tuple[int, ...] = (0, 1)) -> None:
        self.bus.put(keys.tick(self.run), Tick(k=k, t=0.1 * k, robots_live=list(live)))

    def plan(self, k: int, timeout: float = 10.0) -> Plan:
        with self._cv:
            assert self._cv.wait_for(lambda: k in self.plans, timeout), f"no plan {k}"
            return self.plans[k]


@pytest.fixture
def ep() -> Iterator[str]:
    with router() as endpoint:
        yield endpoint


def start_coordinator(kids: Children, ep: str, run: str, inc: int, *extra: str):  # noqa: ANN201
    return kids.spawn(["-m", "hysense.coordinator", "--run", run, "--scenario", str(REPO / "scenarios" / "paper.toml"),
                       "--seed", "0", "--set", "robots.count=2", "--set", f"world.step_timeout={STEP_TIMEOUT}",
                       "--set", "coordinator.goal=2", "--set", "coordinator.tau=0.999",  # goal reached at k = 4
                       "--connect", ep, "--no-record", "--incarnation", str(inc), *extra])


def coord_up(lst: Listener, inc: int) -> bool:
    return wait_until(lambda: any(p.incarnation == inc for p in lst.bus.live("coordinator")), timeout=20.0)


def state(lst: Listener) -> CoordState:
    got = lst.bus.query(keys.coord_state(lst.run), CoordState, timeout=5.0)
    assert len(got) == 1
    return got[0]


def test_lockstep_recovery_gap_repair_loss_done_and_restart(ep: str) -> None:
    run = run_id("coord")
    lst = Listener(ep, run)
    a0, a1 = FakeAgent(ep, run, 0), FakeAgent(ep, run, 1)
    # measurements the agents made before this coordinator existed: recovered from their logs
    a0.log += [meas(0, 0, 0, 0), meas(0, 1, 0, 0)]
    a1.log += [meas(1, 0, 5, 2, "wide")]
    with Children() as kids:
        try:
            coord = start_coordinator(kids, ep, run, 5)
            assert coord_up(lst, 5), kids.stderr(coord)
            assert wait_until(lambda: a0.queries >= 1 and a1.queries >= 1, timeout=10.0)
            # tick 0: plan 0 waits for both reports and reflects both
            lst.tick(0)
            a0.report(0)
            late = threading.Timer(0.2, a1.report, args=(0, (meas(1, 1, 7, 1),)))
            late.start()
            p0 = lst.plan(0)
            late.join()
            assert p0.incarnation == 5 and set(p0.assignments) == {0, 1}
            t7 = next(t for t in p0.targets if t.id == 7)
            assert t7.belief[1] > 0.5 and t7.condition == 0  # agent 1's report k=0 is in plan 0
            t0 = next(t for t in p0.targets if t.id == 0)
            assert t0.belief[0] > 0.8  # recovered from agent 0's log
            # a coordinator's first plan carries the map it was made with; later ones only a changed map
            assert p0.known_map is not None and p0.known_map.version == p0.obstacles_version
            assert p0.coverage is None  # (no frontier exploration: no grid rides on the plans)
            prev = p0
            # ticks 1-2; agent 1's report 2 is lost on the way (it is in its log): repaired by query
            for k in (1, 2, 3):
                lst.tick(k)
                a0.report(k)
                a1.report(k, (meas(1, 1 + k, 7, 1),), publish=k != 2)
                pk = lst.plan(k, timeout=STEP_TIMEOUT + 10)
                assert (pk.known_map is None) == (pk.obstacles_version == prev.obstacles_version), k
                assert pk.known_map is None or pk.known_map.version == pk.obstacles_version
                prev = pk
            assert wait_until(lambda: (1, 3) in state(lst).fused, timeout=5.0)
            # classify target 0 (a third accurate z=0) and target 7: goal 2 → Done
            lst.tick(4)
            a0.report(4, (meas(0, 2, 0, 0),))
            a1.report(4, (meas(1, 5, 7, 1),))
            p4 = lst.plan(4)
            assert p4.classified == 2
            with lst._cv:
                assert lst._cv.wait_for(lambda: lst.done, 5.0)
            # reached at tick 4; Done's k is the newest tick known: meas(1, 5, …) says it was taken at k = 5
            assert lst.done[0].reason == "goal" and lst.done[0].classified == 2 and lst.done[0].k == 5
            done_q = lst.bus.query(keys.done(run), Done, timeout=5.0)
            assert [d.reason for d in done_q] == ["goal"]
            km = lst.bus.query(keys.known_map(run), KnownMap, timeout=5.0)
            assert len(km) == 1 and km[0].version == 11
            assert wait_until(lambda: lst.status and lst.status[-1].classified == 2, timeout=5.0)
            # robot 1 vanishes: its targets go at the next plan
            a1.bus.close()
            assert wait_until(lambda: not lst.bus.newest("agent", 1), timeout=5.0)
            lst.tick(5, live=(0,))
            a0.report(5)
            p5 = lst.plan(5)
            assert set(p5.assignments) == {0}
            before = state(lst)
            held = sorted({m.id for m in a0.log} | {m.id for m in a1.log})
            assert sorted(before.fused) == held
            assert before.refusion_error < 1e-12 and before.recovered_from == 3
            assert before.k == 5  # the last tick planned: every report up to it is in
            # kill the coordinator; a new incarnation rebuilds from the live agents' logs
            pulls = a0.queries
            kill(coord)
            coord2 = start_coordinator(kids, ep, run, 6)
            assert coord_up(lst, 6), kids.stderr(coord2)
            assert wait_until(lambda: a0.queries > pulls, timeout=10.0)
            after = state(lst)
            assert after.incarnation == 6
            assert sorted(after.fused) == sorted(m.id for m in a0.log)  # agent 1 is gone, its log too
            for j in (0,):
                np.testing.assert_allclose(after.beliefs[j], before.beliefs[j], atol=1e-12)
            assert after.recovered_from == len(a0.log) and after.refusion_error < 1e-12
            lst.tick(6, live=(0,))
            a0.report(6)
            p6 = lst.plan(6)
            assert p6.incarnation == 6
            assert p6.known_map is not None and p6.known_map.version == p6.obstacles_version  # its first plan
        finally:
            for b in (a0.bus, a1.bus, lst.bus):
                b.close()


def test_realtime_plans_on_every_tick_without_waiting(ep: str) -> None:
    run = run_id("coordrt")
    lst = Listener(ep, run)
    a0 = FakeAgent(ep, run, 0)
    with Children() as kids:
        try:
            coord = start_coordinator(kids, ep, run, 1, "--realtime", "1")
            assert coord_up(lst, 1), kids.stderr(coord)
            assert wait_until(lambda: a0.queries >= 1, timeout=10.0)
            a0.report(0, (meas(0, 0, 3, 2),))  # processed as it comes, no tick needed
            assert wait_until(lambda: list(state(lst).fused) == [(0, 0)], timeout=10.0, interval=0.1)
            lst.tick(0)
            t3 = next(t for t in lst.plan(0, timeout=5.0).targets if t.id == 3)
            assert t3.belief[2] > 0.5
            for k in (1, 2, 3):  # no reports at all: plans still come, one per tick
                lst.tick(k)
                assert lst.plan(k, timeout=5.0).k == k
        finally:
            for b in (a0.bus, lst.bus):
                b.close()

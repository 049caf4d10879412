"""The agent process against a stand-in world and coordinator on a private router: Report k then
Command k per Observation k, the log queryable, persistence across a restart, and the full re-report
when a new coordinator incarnation appears."""

from __future__ import annotations

import math
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import AgentLog, Command, Measurement, Observation, Report, TargetInfo
from tests.helpers import Children, router, run_id, wait_until

ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 16).astype(np.float32)


def _obs(k: int, seq0: int, target: TargetInfo | None = None) -> Observation:
    ms = [Measurement(id=(0, seq0 + i), robot=0, target=3, sensor="wide", z=i % 3, condition=0, k=k, t=0.1 * k)
          for i in range(2)]
    return Observation(k=k, t=0.1 * k, robot=0, pose=(5.0 + 0.05 * k, 5.0, 0.3), vel=(0.5, 0.0),
                       scan_angles=ANGLES, scan_ranges=np.full(16, 10.0, dtype=np.float32), seen_obstacles=[],
                       seen_targets=[target] if target else [], measurements=ms, neighbors=[])


class Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.events: list[tuple[str, int]] = []
        self.reports: dict[int, Report] = {}
        self.commands: dict[int, Command] = {}

    def on_report(self, key: str, msg: Report) -> None:
        with self.lock:
            self.events.append(("report", msg.k))
            self.reports.setdefault(msg.k, msg)

    def on_cmd(self, key: str, msg: Command) -> None:
        with self.lock:
            self.events.append(("cmd", msg.k))
            self.commands.setdefault(msg.k, msg)


def _agent_args(run: str, ep: str, out: Path, inc: int) -> list[str]:
    return ["-m", "hysense.agents", "--id", "0", "--run", run, "--scenario", "scenarios/paper.toml", "--connect", ep,
            "--out", str(out), "--no-record", "--incarnation", str(inc)]


def test_agent_commands_then_reports_logs_persists_and_re_reports() -> None:
    run = run_id("agent")
    with router() as ep, Children() as kids, tempfile.TemporaryDirectory() as out_dir:
        out = Path(out_dir)
        world = Bus(BusConfig(run, connect=[ep]), role="world", node_id="0", incarnation=1)
        coord: Bus | None = None
        try:
            world.watch_alive(lambda peer, alive: None)
            rec = Recorder()
            world.subscribe(keys.report(run, 0), Report, rec.on_report)
            world.subscribe(keys.cmd(run, 0), Command, rec.on_cmd)
            order: list[str] = []  # one raw subscriber on both keys sees them in the order they were sent
            raw_sub = world.session.declare_subscriber(  # noqa: F841 - kept alive by the reference
                f"{keys.prefix(run)}/robot/0/*", lambda s: order.append(str(s.key_expr).rsplit("/", 1)[1]))
            agent = kids.spawn(_agent_args(run, ep, out, 1))
            assert wait_until(lambda: world.newest("agent", 0) is not None, 30.0), kids.stderr(agent)
            target = TargetInfo(id=3, polygon=[(9.0, 6.0), (10.0, 6.0), (10.0, 7.0)], z_range=(0.0, 1.0))
            for k in range(6):
                world.put(keys.obs(run, 0), _obs(k, 2 * k, target if k == 0 else None))
                assert wait_until(lambda k=k: k in rec.commands and k in rec.reports, 10.0), kids.stderr(agent)
            with rec.lock:  # the command first: the world's barrier waits for it, the coordinator less so
                assert [x for x in order if x != "obs"][:12] == ["cmd", "report"] * 6
                for k in range(6):
                    r = rec.reports[k]
                    assert [m.id for m in r.measurements] == [(0, 2 * k), (0, 2 * k + 1)]
                    assert rec.commands[k].incarnation == 1 and r.mode == "explore"
                    assert 0.0 <= rec.commands[k].v <= 1.0
                assert [t.id for t in rec.reports[0].new_targets] == [3]
                assert rec.reports[1].new_targets == []  # a detection is reported once
            logs = world.query(keys.log(run, 0), AgentLog, timeout=5.0)
            assert len(logs) == 1 and len(logs[0].measurements) == 12 and [t.id for t in logs[0].targets] == [3]

            # kill -9 and restart: the successor holds what its predecessor reported
            kids.procs.remove(agent)
            from tests.helpers import kill

            kill(agent)
            assert wait_until(lambda: world.newest("agent", 0) is None, 10.0)
            agent2 = kids.spawn(_agent_args(run, ep, out, 2))
            assert wait_until(lambda: world.newest("agent", 0) is not None, 30.0), kids.stderr(agent2)
            logs = world.query(keys.log(run, 0), AgentLog, timeout=5.0)
            assert len(logs) == 1 and logs[0].incarnation == 2
            assert {m.id for m in logs[0].measurements} == {(0, i) for i in range(12)}

            # a coordinator incarnation appears: everything is re-reported in the next report
            coord = Bus(BusConfig(run, connect=[ep]), role="coordinator", node_id="0", incarnation=77)
            coord.declare_alive()
            want = {(0, i) for i in range(12)}
            got: set[tuple[int, int]] = set()
            for k in range(10, 40):  # the agent notices the token within a few ticks (bounded)
                world.put(keys.obs(run, 0), _obs(k, 100 + 2 * k))
                assert wait_until(lambda k=k: k in rec.commands and k in rec.reports, 10.0), kids.stderr(agent2)
                with rec.lock:
                    got |= {m.id for m in rec.reports[k].measurements}
                if want <= got:
                    break
            assert want <= got  # everything the log holds went out again
            assert rec.commands[10].incarnation == 2
        finally:
            if coord is not None:
                coord.close()
            world.close()


def test_realtime_agent_acts_on_the_newest_observation_and_loses_nothing() -> None:
    run = run_id("agentrt")
    with router() as ep, Children() as kids, tempfile.TemporaryDirectory() as out_dir:
        world = Bus(BusConfig(run, connect=[ep]), role="world", node_id="0", incarnation=1)
        try:
            world.watch_alive(lambda peer, alive: None)
            rec = Recorder()
            world.subscribe(keys.report(run, 0), Report, rec.on_report)
            world.subscribe(keys.cmd(run, 0), Command, rec.on_cmd)
            agent = kids.spawn(_agent_args(run, ep, Path(out_dir), 1) + ["--realtime", "1"])
            assert wait_until(lambda: world.newest("agent", 0) is not None, 30.0), kids.stderr(agent)
            for k in range(20):  # a burst: faster than one act per observation is guaranteed
                world.put(keys.obs(run, 0), _obs(k, 2 * k))
            assert wait_until(lambda: 19 in rec.commands and 19 in rec.reports, 10.0), kids.stderr(agent)
            with rec.lock:
                ids = {m.id for r in rec.reports.values() for m in r.measurements}
            assert ids == {(0, i) for i in range(40)}
        finally:
            world.close()


def test_lockstep_agent_takes_the_map_with_its_plan_and_asks_only_for_one_that_never_came() -> None:
    """Plan k−1 carries the map it was made with (obstacles_version v, known_map of version v): the
    agent acts on Observation k with nothing else to wait for (the step timeout is long: waiting for
    a map on another key would hold it that long). A plan that names a version it never carried
    (one lost for good) makes the agent ask the latched ``coord/map``, and then act."""
    from hysense.runtime.messages import KnownMap, ObstacleInfo, Plan

    run = run_id("agentmap")
    step_timeout = 60.0
    with router() as ep, Children() as kids, tempfile.TemporaryDirectory() as out_dir:
        world = Bus(BusConfig(run, connect=[ep]), role="world", node_id="0", incarnation=1)
        coord = Bus(BusConfig(run, connect=[ep]), role="coordinator", node_id="0", incarnation=1)
        latched = [KnownMap(version=0, obstacles=[])]
        asked: list[int] = []

        def serve_map() -> KnownMap:
            asked.append(latched[-1].version)
            return latched[-1]

        try:
            world.watch_alive(lambda peer, alive: None)
            coord.serve(keys.known_map(run), serve_map)
            coord.declare_alive()
            rec = Recorder()
            world.subscribe(keys.cmd(run, 0), Command, rec.on_cmd)
            agent = kids.spawn(_agent_args(run, ep, Path(out_dir), 1) + ["--set", f"world.step_timeout={step_timeout}"])
            assert wait_until(lambda: world.newest("agent", 0) is not None, 30.0), kids.stderr(agent)
            time.sleep(0.5)  # the agent sees the coordinator's token

            def plan(k: int, version: int, known: KnownMap | None = None) -> Plan:
                return Plan(k=k, version=k + 1, incarnation=1, assignments={}, targets=[], obstacles_version=version,
                            robot_modes={}, classified=0, goal=6, known_map=known)

            box = ObstacleInfo(id=40, polygon=[(20.0, 20.0), (21.0, 20.0), (21.0, 21.0), (20.0, 21.0)])
            world.put(keys.obs(run, 0), _obs(0, 0))
            assert wait_until(lambda: 0 in rec.commands, 10.0), kids.stderr(agent)
            # plan 0 was made with map version 3 and carries it: Observation 1 is acted on
            coord.put(keys.plan(run), plan(0, 3, KnownMap(version=3, obstacles=[box])))
            time.sleep(0.2)
            before = len(asked)
            world.put(keys.obs(run, 0), _obs(1, 2))
            assert wait_until(lambda: 1 in rec.commands, 20.0), kids.stderr(agent)
            assert len(asked) == before, "asked coord/map for a map its plan carried"
            # plan 1 names version 4 and does not carry it: the agent asks the latched map, then acts
            latched.append(KnownMap(version=4, obstacles=[box]))
            coord.put(keys.plan(run), plan(1, 4))
            time.sleep(0.2)
            world.put(keys.obs(run, 0), _obs(2, 4))
            assert wait_until(lambda: 2 in rec.commands, 20.0), kids.stderr(agent)
            assert asked[before:] == [4], kids.stderr(agent)
        finally:
            coord.close()
            world.close()

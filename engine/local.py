"""The in-process engine: the world (``WorldSim``), the coordinator (``Coordinator``) and every
robot's ``AgentCore`` in one process, stepped in the order the distributed lockstep guarantees, with
no bus. :meth:`LocalEngine.tick` is that order written out; the process shells distribute it:

1. the world senses: Observation k of every robot (world/node.py ``_publish``);
2. each agent acts on Observation k with Plan k−1 and the map and coverage grid that plan carries
   (an agent waits for exactly these: ``agents.inputs.CoordInputs``), giving Command k, then
   Report k. The world takes each Command k as it comes (it acknowledges the measurements the agent
   now holds). Agents do not see each other's tick-k messages, so their order does not matter;
3. the world steps by dt once it holds every Command k (its barrier), the watchdog applied;
4. the coordinator, once it holds every Report k (its barrier), merges them in (k, robot,
   incarnation) order, makes Plan k, decides Done(k), and sends its map and coverage grid when they
   changed. Plan k is what the agents act on at k+1;
5. Done(k) ends the mission at tick k: the truth (trajectory hash included) is the world's as it
   stood at Observation k.

Steps 3 and 4 run concurrently in the distributed run: neither reads what the other writes. Every
process starts as incarnation 1 (the supervisor's first start) and every robot is live throughout
(faults, restarts and realtime pacing are the distributed engine's alone).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hysense.agents.core import AgentCore
from hysense.agents.frontier import CoverageView, view_of
from hysense.agents.log import MeasurementLog, log_path
from hysense.coordinator.core import Coordinator
from hysense.runtime.messages import Command, CoordState, Coverage, Done, KnownMap, Observation, Plan, Report, Truth
from hysense.runtime.scenario import Scenario
from hysense.world.sim import WorldSim, drive

INCARNATION = 1  # of every process: the supervisor's first start


@dataclasses.dataclass(frozen=True)
class TickOutput:
    """What one tick exchanged: the observations, commands and reports of tick k, the coordinator's
    Plan k, and Done(k) if the mission ended at k."""

    k: int
    observations: Sequence[Observation]
    commands: Sequence[Command]
    reports: Sequence[Report]
    plan: Plan
    done: Done | None


class LocalEngine:
    """One mission's three roles in this process. ``scenario``: the full scenario (with truth);
    ``out``: where the agents' measurement logs go (``out/state``), as in a distributed run (None:
    in memory). ``viz``: optional recorders (:class:`engine.record.Recorders`)."""

    def __init__(self, scenario: Scenario, out: Path | None = None, viz: Any = None):
        if scenario.public_view:
            raise ValueError("the engine needs the full scenario (with truth), not its public view")
        sc = self.scenario = scenario
        self.world = WorldSim(sc, redeliver=True)
        self.coordinator = Coordinator(sc, INCARNATION)
        public = sc.public()
        n = len(sc.starts)
        self.agents = [AgentCore(public, r, INCARNATION, MeasurementLog(r, log_path(out, r) if out else None))
                       for r in range(n)]
        self.viz = viz
        self.timeout_ticks = self.world.timeout_ticks
        self.limit = self.world.t_end  # world.time_limit + its margin: then the world stops ticking
        self.watchdog_stops = 0
        self.done: Done | None = None
        self.plan: Plan | None = None  # Plan k−1
        self.planned = -1  # the last k planned
        coord = self.coordinator
        # the agents' liveliness tokens: each robot joins, and its (empty) log is pulled
        for r in range(n):
            coord.on_robot_joined(r, INCARNATION)
        for core in self.agents:
            coord.on_log(core.snapshot(), recovery=True)
        # what the coordinator sends before tick 0: its latched map and coverage grid
        self._maps: list[KnownMap] = [coord.known_map()]
        self._map_version = coord.reg.map_version
        self.coverage_msg: Coverage = coord.coverage_message(0)
        self._coverage: CoverageView | None = view_of(self.coverage_msg)
        self._cov_version = 0
        if viz is not None:
            viz.start(self)

    @property
    def k(self) -> int:
        """The tick to be taken next."""
        return self.world.k

    @property
    def over(self) -> bool:
        """Done came, or sim time passed the time limit and its margin (the world stops ticking)."""
        return self.done is not None or self.world.t > self.limit

    # ------------------------------------------------------------------ one tick

    def tick(self, actions: Mapping[int, tuple[float, float]] | None = None) -> TickOutput:
        """Tick k (module docstring, steps 1–5). ``actions``: (v, w) of some robots that replace
        their agents' Command k (the agents still act and report); None: the agents drive."""
        if self.over:
            raise RuntimeError("the mission is over")
        world, coord = self.world, self.coordinator
        k = world.k
        robots = list(range(world.n))
        obs = world.sense(robots)  # 1
        if self.viz is not None:
            self.viz.world_tick(self, k)
        plan, maps, coverage = self.plan, self._maps, self._coverage  # 2: Plan k−1 and what came with it
        self._maps = []
        cmds: list[Command] = []
        reports: list[Report] = []
        for o in obs:
            core = self.agents[o.robot]
            cmd = core.act(o, plan, maps, coverage)
            world.ack(o.robot, k)
            cmds.append(cmd)
            reports.append(core.report())
            if self.viz is not None:
                self.viz.agent_tick(core)
        newest = {c.robot: (c.k, c.v, c.w) for c in cmds}  # 3
        for r, (v, w) in (actions or {}).items():
            newest[int(r)] = (k, float(v), float(w))
        applied, stopped = drive(k, newest, self.timeout_ticks, robots, world.n)
        self.watchdog_stops += len(stopped)
        world.step(applied)
        contacts = world.physics.take_contacts()
        for rep in sorted(reports, key=lambda r: (r.k, r.robot, r.incarnation)):  # 4
            coord.on_report(rep)
        new_plan = coord.make_plan(k)
        done = coord.done(k)
        events = coord.drain_events()
        if coord.reg.map_version != self._map_version:
            self._map_version = coord.reg.map_version
            self._maps.append(coord.known_map())
        cov_msg = None
        if coord.coverage.version != self._cov_version:
            self._cov_version = coord.coverage.version
            cov_msg = self.coverage_msg = coord.coverage_message(k)
            self._coverage = view_of(cov_msg)
        self.plan, self.planned = new_plan, k
        if done is not None and self.done is None:
            self.done = done  # 5
        if self.viz is not None:
            self.viz.coordinator_tick(self, k, new_plan, events, cov_msg, contacts)
        return TickOutput(k, obs, cmds, reports, new_plan, done)

    def run(self) -> Done | None:
        """Tick until the mission is over; its Done (None: the time limit passed without one)."""
        while not self.over:
            self.tick()
        return self.done

    # ------------------------------------------------------------------ reading

    def truth(self) -> Truth:
        """The world's truth: as it stood at Done's tick once done, else now."""
        return self.world.truth(at=self.done.k if self.done is not None else None,
                                watchdog_stops=self.watchdog_stops)

    def coord_state(self) -> CoordState:
        """The coordinator's state (beliefs, fused ids, refusion error) after the last tick planned."""
        return self.coordinator.state(max(self.planned, 0))

    def poses(self) -> np.ndarray:
        """(N, 3) x, y, θ of every robot now (at the start of tick k)."""
        return self.world.poses().copy()

    def close(self) -> None:
        """Make the agents' logs durable and close them."""
        for core in self.agents:
            try:
                core.mlog.sync()
            finally:
                core.mlog.close()

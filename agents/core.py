"""``AgentCore``: one robot's whole decision, without any bus (the process shell, agents/node.py, and
the in-process engine, engine/, both drive it).

Tick k: the core is fed Observation k, Plan k−1 (None before the first plan, or without a
coordinator), the coordinator's known maps that came since the last tick and its latest coverage
grid, and returns Command k (:meth:`AgentCore.act`), then Report k (:meth:`AgentCore.report`). In
between, the measurement log holds Observation k's measurements (written before the command is
returned: a Command k tells the world they are held here).

What goes into a tick, in order: the known map takes the maps' obstacles, the observation's
detections and the plan's targets; the automaton (``agents.automaton.step``) steps on the pose, the
scan, the neighbours (an exploiting one is the plan's ``robot_modes``), the targets the plan assigns
to this robot (their value as the policy weighs it) and the coverage grid. Nothing else: the same
inputs give the same command and report, which is what makes a lockstep run repeatable.

A tick's inputs are complete when Plan k−1 is in (docs/INTERNALS.md, "The plan's map"): the plan
carries the map and the coverage grid it was made with whenever they changed, so only a plan that
was lost for good leaves the agent without its map (agents/inputs.py; the shell then queries the
latched map). Acting without them would make a run depend on timing.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from hysense.agents import automaton as am
from hysense.agents import frontier, policies
from hysense.agents.control import Gains, Limits
from hysense.agents.guard import command_hold
from hysense.agents.known_map import KnownMap
from hysense.agents.log import MeasurementLog, Resend
from hysense.agents.potential import Neighbour
from hysense.runtime import geometry as geo
from hysense.runtime.fov import reduced_fov
from hysense.runtime.lockstep import PLAN_LAG
from hysense.runtime.messages import AgentLog, Command, Mode, Observation, Plan, Report
from hysense.runtime.messages import KnownMap as KnownMapMsg
from hysense.runtime.scenario import Scenario

if TYPE_CHECKING:
    from hysense.agents.viz import AgentViz

_MODES: dict[str, Mode] = {"explore": "explore", "exploit": "exploit", "idle": "idle"}  # a Report's modes

RESEND_CHUNK = 1000  # measurements re-reported per Report after a coordinator (re)start

log = logging.getLogger("hysense.agent")


def newer_plan(current: Plan | None, msg: Plan) -> bool:
    """Does ``msg`` replace ``current``? The newest by (incarnation, k), and any plan of another
    coordinator incarnation (a restarted coordinator starts its k afresh)."""
    return current is None or (msg.incarnation, msg.k) >= (current.incarnation, current.k) \
        or msg.incarnation != current.incarnation


def in_step(k: int, plan: Plan | None, coordinator_live: bool) -> bool:
    """Does Observation k wait for Plan k−1? Yes when a coordinator is live and in step: its plans
    are not stale (a coordinator catching up after a restart is not). Observation 0 has no plan."""
    return k > 0 and coordinator_live and (plan is None or plan.k >= k - PLAN_LAG)


class AgentCore:
    """One robot's state and decision (module docstring). ``scenario`` is the agents' view (public:
    no truth); ``mlog`` the measurement log (a fresh in-memory one by default); ``realtime``: the
    world drives each command until a newer one comes or its watchdog stops it, which the execution
    guard checks (agents.guard), instead of the lockstep tick.

    Thread-safety: :meth:`act` and :meth:`report` are called by one thread at a time; ``lock``
    guards the log, which :meth:`snapshot` reads from any thread."""

    def __init__(self, scenario: Scenario, robot: int, incarnation: int = 0, mlog: MeasurementLog | None = None,
                 realtime: bool = False):
        sc = scenario
        self.robot = int(robot)
        self.incarnation = int(incarnation)
        self.lock = threading.Lock()
        pl = sc.planner
        self.km = KnownMap(sc.world.size, sc.robots.radius, margin=pl.margin)
        self.km.add_many(((o.id, o.polygon) for o in sc.obstacles),
                         ((t.id, t.polygon, t.z_range) for t in sc.targets))
        policy = sc.mission.policy
        waypoints = None
        if policies.ordering(policy) == "lawnmower":
            spacing = policies.fov_width(reduced_fov(sc.accurate, (0.0, 1.0)).polygon_local)
            waypoints = policies.lawnmower_waypoints(sc.world.size, sc.robots.count, self.robot,
                                                     spacing or 2 * sc.wide.range)
            start = sc.starts[self.robot] if self.robot < len(sc.starts) else (0.0, 0.0, 0.0)
            waypoints, _ = policies.lawnmower_start(waypoints, (start[0], start[1]))
        seq = np.random.SeedSequence([int(sc.seed), 0xA6E, self.robot])
        self.ctx = am.Context(planner=pl, accurate=sc.accurate, gains=Gains.from_cfg(pl),
                              limits=Limits.from_robots(sc.robots), dt=sc.world.dt, radius=sc.robots.radius,
                              km=self.km, rng=np.random.default_rng(seq), policy=policy, waypoints=waypoints,
                              robot=self.robot, wide=(sc.wide.range, sc.wide.fov),
                              realtime_hold=command_hold(sc.world.dt, sc.world.command_timeout) if realtime else None)
        self.by_frontier = pl.explore == "frontier"  # (then a latched coverage grid is asked for with the map)
        for t in sc.targets:  # the targets known beforehand: their reduced FOVs now, not on the first ticks
            self.ctx.fov_reach(t.z_range)
        self.state = am.AgentState()
        self.mlog = mlog if mlog is not None else MeasurementLog(self.robot)
        self.reported_obstacles: set[int] = set(self.mlog.obstacles)
        self.reported_targets: set[int] = set(self.mlog.targets)
        for o in self.mlog.obstacles.values():  # a reloaded log: what this robot found before
            self.km.add_obstacle(o.id, o.polygon)
        for ti in self.mlog.targets.values():
            self.km.add_target(ti.id, ti.polygon, ti.z_range)
        self.ctx.detours.prepare(self.km)  # the path-distance grid of the map known so far, before tick 0
        self.distance = 0.0
        self._last_xy: tuple[float, float] | None = None
        self.ticks = 0
        self._resend = False
        self._resending = Resend(RESEND_CHUNK)
        self._polys: dict[tuple, np.ndarray] = {}  # (target id, plan polygon) -> geo.as_poly of it
        self._pending: tuple | None = None  # what act() leaves for report()
        self.last_obs: Observation | None = None
        self.last_decision: am.Decision | None = None

    # ------------------------------------------------------------------ the log

    def logged(self) -> bool:
        """Does the log hold anything (then a new coordinator is to be re-sent it)?"""
        return bool(len(self.mlog) or self.mlog.obstacles or self.mlog.targets)

    def coordinator_appeared(self, first: bool) -> None:
        """A coordinator incarnation not seen before: a restarted one (not ``first``) is re-sent the
        whole log, and so is the first one seen when the log holds something (this agent restarted)."""
        if not first or self.logged():
            self.request_resend()

    def request_resend(self) -> None:
        """A new coordinator incarnation appeared: re-report the whole log over the next reports."""
        self._resend = True

    def snapshot(self) -> AgentLog:
        """The log as ``robot/{id}/log`` serves it (any thread)."""
        with self.lock:
            return self.mlog.snapshot(self.incarnation)

    # ------------------------------------------------------------------ one tick

    def act(self, obs: Observation, plan: Plan | None, maps: Iterable[KnownMapMsg] = (),
            coverage: frontier.CoverageView | None = None, done: bool = False,
            skipped: Sequence[Observation] = ()) -> Command:
        """Command k on Observation k (module docstring). ``skipped``: older observations not acted on
        (realtime): their detections and measurements are reported with this one, nothing is lost.
        The observation's measurements are in the log when this returns."""
        changed = self._update_map(maps, plan, (*skipped, obs))
        inputs = am.Inputs(
            t=obs.t, pose=(float(obs.pose[0]), float(obs.pose[1]), float(obs.pose[2])),
            vel=(float(obs.vel[0]), float(obs.vel[1])),
            scan_angles=np.asarray(obs.scan_angles, dtype=float),
            scan_ranges=np.asarray(obs.scan_ranges, dtype=float),
            neighbours=self._neighbours(obs, plan), assigned=self._assigned(plan), done=done,
            map_changed=changed, coverage=coverage)
        self.state, dec = am.step(self.state, inputs, self.ctx)
        measurements = list({m.id: m for ob in (*skipped, obs) for m in ob.measurements}.values())
        with self.lock:
            self.mlog.add(measurements, incarnation=self.incarnation)
        self._pending = (obs, tuple(skipped), dec, measurements)
        self.last_obs, self.last_decision = obs, dec
        return Command(k=obs.k, robot=self.robot, incarnation=self.incarnation, v=float(dec.v), w=float(dec.w))

    def report(self) -> Report:
        """Report k of the tick :meth:`act` just decided (pose, velocity, mode, distance, the new
        detections, the measurements, the goal); the detections and the pose go into the log."""
        if self._pending is None:
            raise RuntimeError("report() before act()")
        obs, skipped, dec, measurements = self._pending
        self._pending = None
        xy = (float(obs.pose[0]), float(obs.pose[1]))
        if self._last_xy is not None:
            self.distance += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        seen_o = {o.id: o for ob in (*skipped, obs) for o in ob.seen_obstacles}
        seen_t = {t.id: t for ob in (*skipped, obs) for t in ob.seen_targets}
        new_o = [o for i, o in seen_o.items() if i not in self.reported_obstacles]
        new_t = [t for i, t in seen_t.items() if i not in self.reported_targets]
        fresh = (list(measurements), list(new_o), list(new_t))
        self.reported_obstacles |= {o.id for o in new_o}
        self.reported_targets |= {t.id for t in new_t}
        extra_m, extra_o, extra_t = self._resend_chunk()
        if extra_m or extra_o or extra_t:
            seen = {m.id for m in measurements}
            measurements = measurements + [m for m in extra_m if m.id not in seen]
            new_o = new_o + [o for o in extra_o if o.id not in {x.id for x in new_o}]
            new_t = new_t + [t for t in extra_t if t.id not in {x.id for x in new_t}]
        mode = _MODES.get(dec.mode, "explore")
        report = Report(k=obs.k, robot=self.robot, incarnation=self.incarnation, pose=obs.pose,
                        vel=obs.vel, mode=mode, distance=self.distance, new_obstacles=new_o,
                        new_targets=new_t, measurements=measurements, goal=dec.goal)
        with self.lock:
            self.mlog.add(*fresh, self.incarnation,
                          pose=(obs.k, float(obs.pose[0]), float(obs.pose[1]), float(obs.pose[2])))
        self.ticks += 1
        return report

    def record(self, viz: AgentViz) -> None:
        """Log the last tick to ``viz``, after its command and report are out."""
        obs, dec = self.last_obs, self.last_decision
        if obs is None or dec is None:
            return
        viz.tick(obs.pose, dec, self.state.tree,
                 self.state.last_expansion if dec.tree_updated else None, k=obs.k, t=obs.t)

    # ------------------------------------------------------------------ inputs

    def _update_map(self, maps: Iterable[KnownMapMsg], plan: Plan | None, obs: Sequence[Observation]) -> bool:
        changed = False
        for m in maps:
            for o in m.obstacles:
                changed |= self.km.add_obstacle(o.id, o.polygon)
        for ob in obs:
            for o in ob.seen_obstacles:
                changed |= self.km.add_obstacle(o.id, o.polygon)
            for t in ob.seen_targets:
                changed |= self.km.add_target(t.id, t.polygon, t.z_range)
            if plan is not None:
                for pt in plan.targets:
                    if not self.km.has("target", pt.id):
                        changed |= self.km.add_target(pt.id, pt.polygon, pt.z_range)
        return changed

    def _neighbours(self, obs: Observation, plan: Plan | None) -> list[Neighbour]:
        modes = plan.robot_modes if plan is not None else {}
        return [Neighbour((float(n.pose[0]), float(n.pose[1])), modes.get(n.id) == "exploit")
                for n in obs.neighbors if n.id != self.robot]

    def _assigned(self, plan: Plan | None) -> list[am.TargetView]:
        if plan is None or policies.ordering(self.ctx.policy) == "lawnmower":
            return []
        ids = set(plan.assignments.get(self.robot, ()))
        out = []
        polys = self._polys
        for pt in plan.targets:
            if pt.id in ids and not pt.classified:
                key = (pt.id, tuple(pt.polygon))  # the plan repeats the same polygons every tick: convert once
                poly = polys.get(key)
                if poly is None:
                    if len(polys) > 4096:
                        polys.clear()
                    poly = polys[key] = geo.as_poly(pt.polygon)
                    poly.flags.writeable = False  # shared between ticks: nobody may change it
                out.append(am.TargetView(pt.id, poly, (float(pt.z_range[0]), float(pt.z_range[1])),
                                         policies.target_value(self.ctx.policy, pt.value)))
        return out

    def _resend_chunk(self) -> tuple[list, list, list]:
        if self._resend:
            self._resend = False
            log.info("new coordinator: re-reporting %s", self._resending.start(self.snapshot()))
        return self._resending.chunk()

"""The coordinator's state machine, without any bus: reports in, plans out.

``Coordinator`` holds the registry (targets, beliefs, known map), the robots as reported, the current
assignment and the mission's end. The process shell (``coordinator/node.py``) calls

- ``on_report(report)`` for every ``Report`` (returns whether the agent's log must be pulled: a gap in k),
- ``on_log(log, recovery)`` with every ``AgentLog`` pulled (at start, after a restart, on a gap),
- ``on_robot_joined(id, incarnation)`` / ``on_robot_lost(id)`` from the liveliness tokens,
- ``make_plan(k)`` once per tick (assignments recomputed only after an event: a detection, a new
  obstacle, a fused measurement, a robot lost or joined — §IV-A),
- ``done(k)``, ``status(k)``, ``state(k)``, ``known_map()`` for the other messages, and drains ``events``.

The mission ends at Done(k): a measurement taken after k is not fused (it is counted in
``after_done``), so the beliefs and W1 read afterwards are the mission's at its end, though the world
may step past k before Done reaches it. Time is the lockstep tick: t = k · world.dt. Distances are
Euclidean from the robot's last reported position (its start pose before its first report) to the
target polygon.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from hysense.coordinator import assign as asg
from hysense.coordinator import info
from hysense.coordinator import mission as ms
from hysense.coordinator.coverage import CoverageMap
from hysense.coordinator.fusion import MeasId
from hysense.coordinator.registry import AddResult, Registry, TargetStatus
from hysense.coordinator.tau import TauValues
from hysense.runtime import coverage as cov
from hysense.runtime import policies
from hysense.runtime.messages import (
    AgentLog,
    CoordState,
    Coverage,
    Done,
    KnownMap,
    Measurement,
    Plan,
    PlanTarget,
    Report,
    Status,
)
from hysense.runtime.scenario import Scenario
from hysense.runtime.sensor_model import SensorModel

RNG_KEY = 0xC00D  # spawn key of the coordinator's own stream under SeedSequence(scenario.seed)
MAX_SLOTS = 4  # robots per target the Hungarian rule values (marginal information of the 1st … 4th)


@dataclasses.dataclass
class RobotInfo:
    id: int
    incarnation: int = -1
    live: bool = False
    pose: tuple[float, float, float] | None = None
    mode: str = "idle"
    last_k: int | None = None  # k of the last report of this incarnation
    odometry: float = 0.0  # last reported distance (this incarnation's counter)
    distance: float = 0.0  # total distance credited to this robot over all incarnations
    lost_incarnation: int = -1  # the newest incarnation whose token vanished: its reports do not revive it


@dataclasses.dataclass(frozen=True)
class Event:
    k: int
    level: str  # "info" | "warn" | "debug"
    text: str


@dataclasses.dataclass(frozen=True)
class TargetView:
    """One target's numbers for plans and the viewer."""

    id: int
    belief: np.ndarray
    entropy: float
    value: float
    status: TargetStatus
    condition: int | None


class Coordinator:
    """Pure coordinator state (module docstring)."""

    def __init__(self, scenario: Scenario, incarnation: int = 0):
        self.scenario = scenario if scenario.public_view else scenario.public()
        sc = self.scenario
        self.incarnation = incarnation
        self.model = SensorModel.from_cfg(sc.sensor_model)
        self.reg = Registry.from_scenario(sc, self.model)
        self.cfg = sc.coordinator
        self.policy = policies.canonical(sc.mission.policy)
        spec = policies.get(self.policy)  # its rule and plan value resolved once (runtime/policies.py)
        self._rule = None if spec.rule is None else policies.resolve(spec.rule, f"policy {self.policy}'s rule")
        self._plan_value = None if spec.plan_value is None else policies.resolve(spec.plan_value,
                                                                                 f"policy {self.policy}'s plan value")
        self.policy_params = dict(sc.policy_params)  # the policy's own parameters ([policy], with defaults)
        self.dt = sc.world.dt
        self.time_limit = sc.world.time_limit
        self.table = self.model.table("accurate")
        self.robots: dict[int, RobotInfo] = {}
        self.assignments: asg.Assignment = {}
        self.events: list[Event] = []
        self.k = -1
        self.plan_version = 0
        self._plan_key: object = None
        self._dirty = True
        self._done: Done | None = None
        self.after_done: set[MeasId] = set()  # measurements taken after Done's k: not fused
        self.newest_measurement = -1  # the latest tick a measurement offered before Done was taken at
        self.recovered_from = 0
        self.repaired = 0
        self.restarts_seen = 0
        self.stale_reports = 0
        self._views: dict[int, tuple[tuple[int, bool], TargetView]] = {}
        self._plan_targets: dict[int, tuple[TargetView, object, object, PlanTarget]] = {}  # (view, polygon, z, entry)
        self._slots: dict[int, tuple[int, np.ndarray]] = {}
        self._commit: dict[int, tuple[int, int]] = {}  # robot → (target, its accurate readings when assigned)
        self.rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(RNG_KEY,)))
        self.coverage = CoverageMap(cov.GridSpec(sc.world.size, sc.coordinator.coverage_cell), sc.wide.range,
                                    sc.wide.fov)
        self._obstacle_polys: tuple[int, list[np.ndarray]] = (-1, [])
        self.tau = TauValues(sc, self.model, self.reg)  # info-tau's gains and routes (coordinator/tau.py)
        self.all_targets_known = sc.prior.targets == "all"  # (then "all classified" ends a budget mission)
        self.curve = ms.CurveLog()  # the beliefs' changes over the mission (CoordState.curve)

    # ------------------------------------------------------------------ inputs

    def _event(self, k: int, text: str, level: str = "info") -> None:
        self.events.append(Event(k, level, text))

    def _robot(self, rid: int) -> RobotInfo:
        r = self.robots.get(rid)
        if r is None:
            r = self.robots[rid] = RobotInfo(rid)
        return r

    def _absorb(self, res: AddResult, k: int, who: str) -> None:
        for j in res.detected:
            self._event(k, f"target {j} detected ({who})")
        for j in res.new_targets:
            if j not in res.detected:
                self._event(k, f"target {j} geometry known ({who})")
        for o in res.new_obstacles:
            self._event(k, f"obstacle {o} detected ({who})")
        for j in res.newly_classified:
            b = self.reg.belief(j)
            cls = self.model.classes[int(np.argmax(b))]
            self._event(k, f"target {j} classified as {cls} (p = {b.max():.3f}, {who})")
        if res.rejected:
            self._event(k, f"{res.rejected} measurement(s) from {who} do not fit the sensor model", "warn")
        if res.changed:
            self._dirty = True
        self.curve.fused(self.reg.measurements[i].target for i in res.fused)

    def on_report(self, rep: Report) -> bool:
        """Merge one report. Returns True when the agent's log should be pulled (a gap in k: a report
        of this incarnation was lost). A report from an older incarnation than one already seen (a
        zombie) still contributes its detections and measurements (they are real), not its pose."""
        self.k = max(self.k, rep.k)
        r = self._robot(rep.robot)
        gap = False
        hole = self.coverage.missing(rep.robot, rep.k) if rep.incarnation >= r.incarnation else None
        if hole is not None:  # poses the coverage grid lacks (reports lost around a restart): pull the log
            gap = True
            self._event(rep.k, f"robot {rep.robot}: poses {hole[0]}..{hole[1]} missing; pulling its log", "debug")
        if rep.incarnation < r.incarnation:
            self.stale_reports += 1
        else:
            if rep.incarnation > r.incarnation:
                if r.incarnation >= 0:
                    self.restarts_seen += 1
                    self._event(rep.k, f"robot {rep.robot} incarnation {rep.incarnation} reports")
                r.incarnation = rep.incarnation
                r.last_k = None
                r.odometry = 0.0
            elif r.last_k is not None and rep.k > r.last_k + 1:
                gap = True
                self._event(rep.k, f"robot {rep.robot}: reports {r.last_k + 1}..{rep.k - 1} missing; "
                                   f"pulling its log", "warn")
            if r.last_k is None or rep.k > r.last_k:
                r.last_k = rep.k
                r.pose = rep.pose
                r.mode = rep.mode
                self.coverage.observe(rep.robot, rep.k, rep.pose, rep.goal)
                # odometry: credit increments; a counter that restarted from 0 is credited from 0
                d = rep.distance
                r.distance += d - r.odometry if d >= r.odometry else d
                r.odometry = d
            if not r.live and rep.incarnation > r.lost_incarnation:
                r.live = True
                self._dirty = True
        res = self.reg.add(rep.new_targets, rep.new_obstacles, self._in_mission(rep.measurements), k=rep.k)
        self._absorb(res, rep.k, f"robot {rep.robot}")
        for mid in res.fused:
            m = self.reg.measurements[mid]
            if m.sensor == "accurate":
                self._event(rep.k, f"robot {m.robot} measured target {m.target}: z = {m.z}, "
                                   f"λ = {m.condition}", "debug")
        return gap

    def _in_mission(self, measurements: Sequence[Measurement]) -> Sequence[Measurement]:
        """The measurements taken up to Done's k (all of them before Done); the rest go to ``after_done``."""
        done = self._done
        if done is None:
            for m in measurements:
                if m.k > self.newest_measurement:
                    self.newest_measurement = m.k
            return measurements
        keep = [m for m in measurements if m.k <= done.k]
        if len(keep) < len(measurements):
            self.after_done.update(m.id for m in measurements if m.k > done.k)
        return keep

    def on_log(self, log: AgentLog, recovery: bool = False) -> int:
        """Merge an agent's log (recovery at start, or repair of a gap). Returns measurements newly
        fused from it."""
        k = max(self.k, 0)
        res = self.reg.add(log.targets, log.obstacles, self._in_mission(log.measurements), k=k)
        self._absorb(res, k, f"log of robot {log.robot}")
        for pk, x, y, th in log.poses:
            self.coverage.observe(log.robot, pk, (x, y, th))
        n = len(res.fused)
        if recovery:
            self.recovered_from += n
        else:
            self.repaired += n
        if n or recovery:
            what = "recovered" if recovery else "repaired"
            self._event(k, f"{what} {n} measurement(s) from the log of robot {log.robot} "
                           f"({len(log.measurements)} held)")
        return n

    def on_robot_joined(self, rid: int, incarnation: int) -> None:
        r = self._robot(rid)
        if incarnation < r.incarnation or incarnation <= r.lost_incarnation:
            return
        if incarnation > r.incarnation:
            if r.incarnation >= 0:
                self.restarts_seen += 1
            r.incarnation = incarnation
            r.last_k = None
            r.odometry = 0.0
        if not r.live:
            r.live = True
            self._dirty = True
            self._event(max(self.k, 0), f"robot {rid} joined (incarnation {incarnation})")

    def on_robot_lost(self, rid: int, incarnation: int | None = None) -> None:
        """The robot's token vanished: it loses its assignments at the next plan (and they go to the
        others). A token of an older incarnation vanishing does not concern the current one."""
        r = self.robots.get(rid)
        if r is None or not r.live or (incarnation is not None and incarnation < r.incarnation):
            return
        r.live = False
        r.lost_incarnation = max(r.lost_incarnation, r.incarnation)
        self.coverage.forget_goal(rid)
        held = self.assignments.pop(rid, [])
        self._dirty = True
        self._event(max(self.k, 0), f"robot {rid} lost; its targets {held} are reassigned", "warn")

    # ------------------------------------------------------------------ derived numbers

    def view(self, tid: int) -> TargetView:
        """Belief, H(X_j), V_j and status of one target (cached until the next fusion into it)."""
        rec = self.reg.targets[tid]
        key = (rec.belief.n, rec.detected)
        hit = self._views.get(tid)
        if hit is not None and hit[0] == key:
            return hit[1]
        b = rec.belief.belief
        cond = rec.belief.condition
        value = info.info_value(b, self.table, cond, self.model.cond_prior)
        v = TargetView(tid, b, float(info.entropy(b)), value, self.reg.status(tid), cond)
        self._views[tid] = (key, v)
        return v

    def slot_values(self, tid: int) -> np.ndarray:
        """(MAX_SLOTS,) the value of a 1st, 2nd, … robot on the target (cached like :meth:`view`)."""
        rec = self.reg.targets[tid]
        hit = self._slots.get(tid)
        if hit is not None and hit[0] == rec.belief.n:
            return hit[1]
        sv = info.slot_values(rec.belief.belief, self.table, rec.belief.condition, self.model.cond_prior,
                              MAX_SLOTS)
        self._slots[tid] = (rec.belief.n, sv)
        return sv

    def live_robots(self) -> list[int]:
        return sorted(r.id for r in self.robots.values() if r.live)

    def position(self, rid: int) -> tuple[float, float] | None:
        r = self.robots.get(rid)
        if r is not None and r.pose is not None:
            return (r.pose[0], r.pose[1])
        if 0 <= rid < len(self.scenario.starts):
            s = self.scenario.starts[rid]
            return (s[0], s[1])
        return None

    def total_distance(self) -> float:
        return float(sum(r.distance for r in self.robots.values()))

    def classified_per_metre(self) -> float:
        """Classified targets per metre travelled so far (the live stand-in for η (30): the truth, and
        so W, is unknown to the coordinator)."""
        d = self.total_distance()
        return len(self.reg.classified()) / d if d > 0 else 0.0

    # ------------------------------------------------------------------ assignment and plan

    def update_assignments(self) -> asg.Assignment:
        """Recompute the assignment with the mission's policy: its rule from runtime/policies.py's registry
        (the built-in ones in coordinator/rules.py), over the live robots and the candidates."""
        robots = [r for r in self.live_robots() if self.position(r) is not None]
        cands = self.reg.candidates()
        cap = self.cfg.max_reads
        if cap is not None:  # a target that has had its readings is passed over (coordinator.max_reads)
            cands = [j for j in cands if self.reg.targets[j].belief.n_accurate < cap]
        prev = self.assignments
        if self._rule is None or not robots:
            new: asg.Assignment = {r: [] for r in robots}
        else:
            pos = np.array([self.position(r) for r in robots], dtype=float).reshape(-1, 2)
            polys = [self.reg.targets[j].shape for j in cands]
            dist = asg.distance_matrix(pos, polys)
            new = self._rule(self, robots, cands, dist)  # the policy's rule (runtime/policies.py)
        changes = [f"{r}→{new[r]}" for r in robots if new[r] != prev.get(r, [])]
        if changes:
            self._event(max(self.k, 0), "assignments: " + ", ".join(changes))
        self.assignments = new
        self._dirty = False
        return new

    def assign_committed(self, robots: list[int], cands: list[int], dist: np.ndarray,
                         place: Callable[[list[int], list[int], np.ndarray], asg.Assignment]) -> asg.Assignment:
        """One target per robot, with commitment (info-gain, info-voi, info-tau): a robot keeps its
        target until an accurate reading of it is fused (by anyone) or it leaves the candidates;
        ``place(free, open, dist)`` places only the robots that are free, among the targets nobody holds.
        (Beliefs move with every wide reading, and re-ranking on each would turn robots around mid-way.)"""
        held: dict[int, int] = {}
        for r in robots:
            c = self._commit.get(r)
            if c is not None and c[0] in cands and self.reg.targets[c[0]].belief.n_accurate == c[1]:
                held[r] = c[0]
        free = [r for r in robots if r not in held]
        open_t = [j for j in cands if j not in held.values()]
        rows = [robots.index(r) for r in free]
        cols = [cands.index(j) for j in open_t]
        placed = place(free, open_t, dist[np.ix_(rows, cols)])
        out: asg.Assignment = {r: [held[r]] if r in held else list(placed.get(r, [])) for r in robots}
        self._commit = {r: (ts[0], self.reg.targets[ts[0]].belief.n_accurate) for r, ts in out.items() if ts}
        return out

    def not_counted(self, cands: list[int]) -> list[int]:
        """The candidates the stopping rule does not count yet (all of them with "classified", whose
        candidates are unclassified already; the unmeasured ones with "measured"), or all candidates
        when every one is counted."""
        if self.scenario.mission.stop != "measured":
            return cands
        measured = set(self.reg.measured())
        keep = [j for j in cands if j not in measured]
        return keep or cands

    def make_plan(self, k: int) -> Plan:
        """Plan k: assignments (recomputed if an event happened), every target with known geometry,
        robot modes. ``version`` bumps whenever anything but k changed."""
        self.k = max(self.k, k)
        if self._dirty:
            self.update_assignments()
        live = self.live_robots()
        assignments = {r: list(self.assignments.get(r, [])) for r in live}
        targets = []
        for j in self.reg.with_geometry():
            rec = self.reg.targets[j]
            v = self.view(j)
            hit = self._plan_targets.get(j)
            if hit is not None and hit[0] is v and hit[1] is rec.polygon and hit[2] == rec.z_range:
                targets.append(hit[3])  # nothing about it changed: the same (immutable) entry
                continue
            pt = PlanTarget(
                id=j, polygon=[(float(x), float(y)) for x, y in rec.shape],
                z_range=rec.z_range or (0.0, 0.0), belief=[float(p) for p in v.belief],
                value=v.value if self._plan_value is None else self._plan_value(self, j),
                entropy=v.entropy, classified=v.status == TargetStatus.CLASSIFIED, condition=v.condition)
            self._plan_targets[j] = (v, rec.polygon, rec.z_range, pt)
            targets.append(pt)
        modes = {r: self.robots[r].mode for r in live}
        classified = len(self.reg.classified())
        self.curve.row(k, self.reg.targets, self.total_distance())
        self.coverage.flush(self.obstacle_polygons(), k)
        key = (tuple(sorted((r, tuple(a)) for r, a in assignments.items())), tuple(targets),
               self.reg.map_version, tuple(sorted(modes.items())), classified, self.coverage.version)
        if key != self._plan_key:
            self._plan_key = key
            self.plan_version += 1
        return Plan(k=k, version=self.plan_version, incarnation=self.incarnation, assignments=assignments,
                    targets=targets, obstacles_version=self.reg.map_version, robot_modes=modes,
                    classified=classified, goal=self.cfg.goal, coverage_version=self.coverage.version)

    # ------------------------------------------------------------------ other messages

    def known_map(self) -> KnownMap:
        return KnownMap(version=self.reg.map_version, obstacles=self.reg.obstacle_list())

    def obstacle_polygons(self) -> list[np.ndarray]:
        """The known obstacles' polygons (cached per map version): what blocks the coverage's view."""
        if self._obstacle_polys[0] != self.reg.map_version:
            polys = [np.asarray(o.polygon, dtype=float) for o in self.reg.obstacle_list()]
            self._obstacle_polys = (self.reg.map_version, polys)
        return self._obstacle_polys[1]

    def coverage_message(self, k: int) -> Coverage:
        return self.coverage.message(k)

    def coverage_share(self) -> float:
        """The share of the cells outside every known obstacle that the team's wide FOV has seen."""
        return self.coverage.share(cov.free_cells(self.coverage.spec, self.obstacle_polygons()))

    def done(self, k: int) -> Done | None:
        """``Done`` once the mission's stopping rule says so (coordinator/mission.py: the goal number of
        targets classified, ``mission.stop = "classified"``, or measured by the accurate sensor,
        ``"measured"``, the paper's rule, §IV-A; a budget spent, ``"budget"``), or t = k·dt reaches the
        time limit; the same message from then on.

        Its k is the newest tick known here: k itself, or a later one when this coordinator is
        catching up (a restarted one steps through every tick from the earliest report it holds,
        and the logs it recovered from hold measurements of later ticks): the mission ends where
        what was fused ends (no earlier than its newest measurement), and measurements taken after it
        are not fused (see the module doc)."""
        if self._done is not None:
            return self._done
        mission = self.scenario.mission
        n = len(self.reg.classified())
        n_measured = len(self.reg.measured())
        p = ms.Progress(k * self.dt, self.total_distance(), n, n_measured, len(self.reg.targets),
                        self.all_targets_known)
        reason = ms.stop_reason(mission, self.cfg.goal, self.time_limit, p)
        if reason is not None:
            end = max(k, self.k, self.newest_measurement)
            t = end * self.dt
            self._done = Done(k=end, t=t, reason=reason, classified=n, measured=n_measured)
            count = n_measured if mission.stop == "measured" else n
            goal = p.targets if mission.stop == "budget" else self.cfg.goal
            self._event(k, f"done: {reason} at t = {t:.1f} s, team distance {p.distance:.1f} m, {count}/{goal} "
                           f"{mission.stop} ({n} classified, {n_measured} measured)")
            self.curve.row(end, self.reg.targets, p.distance, end=True)
        return self._done

    def status(self, k: int) -> Status:
        wide, acc = self.reg.counts()
        return Status(k=k, t=k * self.dt, classified=len(self.reg.classified()), goal=self.cfg.goal,
                      distance=self.total_distance(), measurements_wide=wide, measurements_accurate=acc,
                      detected=self.reg.detected_count(), measured=len(self.reg.measured()))

    def state(self, k: int) -> CoordState:
        err = self.reg.refusion_error()
        return CoordState(k=k, incarnation=self.incarnation, fused=self.reg.fused_ids(),
                          beliefs={j: [float(p) for p in b] for j, b in self.reg.beliefs().items()},
                          classified=self.reg.classified(), refusion_error=err if math.isfinite(err) else 1.0,
                          recovered_from=self.recovered_from, restarts_seen=self.restarts_seen,
                          curve=list(self.curve.rows))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

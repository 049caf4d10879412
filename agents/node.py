"""The agent process of one robot: wires the bus to the automaton (``python -m agents --id I …``).

Loop (lockstep): on ``Observation k`` (and, when a coordinator is live and in step, ``Plan
k−1``: waited for up to world.step_timeout, else the last plan is used) → update the known map (own
detections, the coordinator's latched ``coord/map``, targets of the plan) → automaton → controls →
publish ``Command k`` (first: the world's barrier waits for it), THEN ``Report k`` (pose, vel, mode,
distance, new detections, the observation's measurements, goal). In realtime mode each observation is
acted on as it comes, with the latest plan.

Who acts (docs/INTERNALS.md, "Who acts"; :class:`runtime.lockstep.Sequencer`): in lockstep, an
observation that finds the agent idle and its plan there is acted on at once on the Zenoh thread that
decoded it; one that misses only its plan (or that plan's map) is acted on by the Zenoh thread that
brings it; anything else, and an observation whose plan has not come within 0.2 s, by the loop. One
tick is acted on at a time, in order.

Lost messages (runtime/gaps.py): the last Commands and Reports are served by k; a request for one
not sent yet is held until it is, and makes the agent ask for what it misses (``_chase``).

The measurement log (``agents.log``) is written before the command and the report go out, served on
``robot/{id}/log`` and re-reported in full (chunked over the next reports) whenever a new coordinator
incarnation appears.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Sequence

import numpy as np

from agents import automaton as am
from agents import frontier, policies
from agents.control import Gains, Limits
from agents.known_map import KnownMap
from agents.log import MeasurementLog, Resend, log_path
from agents.potential import Neighbour
from agents.viz import AgentViz
from runtime import geometry as geo
from runtime import keys, trace
from runtime.bus import Peer
from runtime.fov import reduced_fov
from runtime.gaps import RoundTrip
from runtime.lockstep import Barrier, Sequencer
from runtime.messages import Command, Coverage, Done, Observation, Plan, Report
from runtime.messages import KnownMap as KnownMapMsg
from runtime.node import Node, NodeArgs, add_node_args, profiled
from runtime.repair import Fetcher, Sender, serve

RESEND_CHUNK = 1000  # measurements re-reported per Report after a coordinator (re)start


class AgentNode(Node):
    role = "agent"

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        self.robot = int(args.node_id)
        # observations, acted on in order by whichever thread completes their inputs (runtime/lockstep.py)
        self.inbox: Sequencer[Observation] = Sequencer(lambda o: o.k, self._plan_ready, self._act_here,
                                                       lambda: self.args.lockstep and not self.stopping)
        # Plan k−1 of a live coordinator (its timeout is set with the scenario's step timeout)
        self.plans: Barrier[str, Plan] = Barrier(self._coord_participants, 0.0, stop=self.stop_event, keep=8)
        self.plan: Plan | None = None
        self._lock = threading.Lock()
        self._maps: list[KnownMapMsg] = []
        self._map_version = -1  # of the latest coord/map received
        self._map_cv = threading.Condition(self._lock)
        self._done = False
        self._coord_incs: set[int] = set()
        self._resend = False
        self._resending = Resend(RESEND_CHUNK)
        self.reported_obstacles: set[int] = set()
        self.reported_targets: set[int] = set()
        self.distance = 0.0
        self._last_xy: tuple[float, float] | None = None
        self.ticks = 0
        self.map_late = 0  # observations that came before their plan's map (then waited for)
        self.map_waits = 0  # plans whose map did not come within the step timeout
        self.t_act = 0.0  # s spent in act(), recording included
        self.t_viz = 0.0  # s of it spent logging to Rerun
        self._polys: dict[tuple, np.ndarray] = {}  # (target id, plan polygon) -> geo.as_poly of it
        self._coverage: frontier.CoverageView | None = None  # the latest coord/coverage

    # ------------------------------------------------------------------ set-up

    def setup(self) -> None:
        sc = self.scenario
        if sc is None:
            raise RuntimeError("the agent needs --scenario")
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
                              robot=self.robot, wide=(sc.wide.range, sc.wide.fov))
        self._frontier = pl.explore == "frontier"  # then a plan's coverage is waited for like its map
        for t in sc.targets:  # the targets known beforehand: their reduced FOVs now, not on the first ticks
            self.ctx.fov_reach(t.z_range)
        self.state = am.AgentState()
        path = log_path(self.args.out, self.robot) if self.args.out is not None else None
        self.mlog = MeasurementLog(self.robot, path)
        if self.mlog.reloaded:
            self.log.info("reloaded %d logged items from %s", self.mlog.reloaded, path)
            self.reported_obstacles |= set(self.mlog.obstacles)
            self.reported_targets |= set(self.mlog.targets)
            for o in self.mlog.obstacles.values():
                self.km.add_obstacle(o.id, o.polygon)
            for t in self.mlog.targets.values():
                self.km.add_target(t.id, t.polygon, t.z_range)
        if self._coord_incs and (len(self.mlog) or self.mlog.obstacles or self.mlog.targets):
            self._resend = True  # a coordinator was seen before the log was loaded (on_peer runs before setup)
        self.ctx.detours.prepare(self.km)  # the path-distance grid of the map known so far, before tick 0
        self.viz = AgentViz(self.rec, self.robot)
        run = self.run_id
        self.report_pub = self.bus.publisher(keys.report(run, self.robot))
        self.cmd_pub = self.bus.publisher(keys.cmd(run, self.robot))
        self.plans.timeout = float(sc.world.step_timeout)
        self.bus.subscribe(keys.obs(run, self.robot), Observation, self._on_obs)
        self.bus.subscribe(keys.plan(run), Plan, self._on_plan)
        self.bus.subscribe(keys.known_map(run), KnownMapMsg, self._on_map)
        self.bus.subscribe(keys.coverage(run), Coverage, self._on_map)
        self.bus.subscribe(keys.done(run), Done, self._on_done)
        self.bus.serve(keys.log(run, self.robot), self._serve_log)
        # gap repair (docs/PROTOCOL.md §5): our last Commands and Reports by k; see _chase
        self.fetcher = Fetcher(self.bus, RoundTrip(), timeout=float(sc.world.step_timeout))
        self.cmd_out, self.report_out = (Sender(key, on_held=self._chase) for key in (
            keys.cmd(run, self.robot), keys.report(run, self.robot)))
        self._repair_q = [serve(self.bus, s.key, lambda _key, s=s: s) for s in (self.cmd_out, self.report_out)]

    # ------------------------------------------------------------------ handlers (zenoh's threads)

    def _on_obs(self, key: str, msg: Observation) -> None:
        if msg.robot == self.robot:
            trace.event("obs", msg.k)
            self.inbox.push(msg)

    def _act_here(self, msg: Observation) -> None:
        """Act on ``msg`` on the Zenoh thread that completed its inputs (the Sequencer decided)."""
        prof = self.callback_profiler  # (HYSENSE_PROFILE: cProfile sees the loop's thread only)
        if prof is not None:
            prof.enable()
        try:
            self.plans.release(msg.k - 1)  # as the loop's wait for it would
            self.act(msg)
        finally:
            if prof is not None:
                prof.disable()

    def _plan_ready(self, k: int) -> bool:
        """Is everything Observation k waits for here (Plan k−1 of a live coordinator in step)?"""
        if not self._coordinator_in_step(k) or not self.plans.owed():
            return True
        return self.plans.complete(k - 1) and self._map_ready()

    def _chase(self, k: int) -> None:
        """(Zenoh's thread.) Asked for our k before we sent it: fetch Observation k from the world, else
        Plan k−1 from the coordinator (§5): what we act on comes only from its own sender."""
        if not self.args.lockstep or self.stopping:
            return
        newest = self.inbox.newest
        key = keys.obs(self.run_id, self.robot)
        if newest < k:
            self.fetcher.fetch(key, k, Observation.decode, self._on_obs)
        elif newest == k and self._coordinator_in_step(k) and not self.plans.complete(k - 1):
            self.fetcher.fetch(keys.plan(self.run_id), k - 1, Plan.decode, self._on_plan)

    def _on_plan(self, key: str, msg: Plan) -> None:
        with self._lock:
            if self.plan is None or (msg.incarnation, msg.k) >= (self.plan.incarnation, self.plan.k) \
                    or msg.incarnation != self.plan.incarnation:
                self.plan = msg
        trace.event("plan", msg.k)
        self.plans.offer(msg.k, "coordinator", msg)
        self.inbox.kick()

    def _on_map(self, key: str, msg: KnownMapMsg | Coverage) -> None:
        with self._map_cv:
            if isinstance(msg, Coverage):
                self._coverage = frontier.view_of(msg)
            else:
                self._maps.append(msg)
                self._map_version = msg.version
            self._map_cv.notify_all()
        if key:  # (not for a map the loop queried for: it is acting, or about to)
            self.inbox.kick()

    def _map_ready(self, locked: bool = False) -> bool:
        """Has the map the current plan was made with (``Plan.obstacles_version``) arrived? The
        coordinator sends it right after that plan, on another key, so it can come after the next
        observation; acting without it would make a lockstep run depend on timing. Exploring by
        frontier, the plan's coverage grid (``Plan.coverage_version``) is waited for alike."""
        if not locked:
            with self._lock:
                return self._map_ready(locked=True)
        if self.plan is None:
            return True
        if self._frontier and (self._coverage is None or self._coverage.version < self.plan.coverage_version):
            return False
        return self._map_version >= self.plan.obstacles_version

    def _wait_map(self, k: int, timeout: float) -> None:
        """Wait for the current plan's map (lockstep); after ``timeout``, ask for the latched map."""
        with self._map_cv:
            if self._map_cv.wait_for(lambda: self.stopping or self._map_ready(locked=True), timeout):
                return
            want = self.plan.obstacles_version if self.plan is not None else -1
        self.map_waits += 1
        self.log.warning("tick %d: no map version %d within %.1f s: asking for it", k, want, timeout)
        self._query_map(timeout, logging.WARNING)

    def _query_map(self, timeout: float, level: int) -> None:
        """Ask ``coord/map`` for the latched map (and ``coord/coverage`` for the latched grid when
        exploring by frontier) and take what comes (a failure is logged at ``level``)."""
        asks: list[tuple[str, type[KnownMapMsg] | type[Coverage]]] = [(keys.known_map(self.run_id), KnownMapMsg)]
        if self._frontier:
            asks.append((keys.coverage(self.run_id), Coverage))
        for key, cls in asks:
            try:
                for m in self.bus.query(key, cls, timeout=timeout):
                    self._on_map("", m)
            except Exception as exc:
                self.log.log(level, "%s query: %s", key, exc)

    def _on_done(self, key: str, msg: Done) -> None:
        self._done = True

    def _serve_log(self) -> object:
        with self._lock:
            return self.mlog.snapshot(self.incarnation)

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "coordinator" and alive and peer.incarnation not in self._coord_incs:
            first = not self._coord_incs
            self._coord_incs.add(peer.incarnation)
            mlog = getattr(self, "mlog", None)  # (None: before setup)
            if not first or (mlog is not None and (len(mlog) or mlog.obstacles or mlog.targets)):
                self._resend = True
        self.plans.poke()
        self.inbox.wake()  # an observation queued for its plan: the loop decides now, not in 0.2 s

    # ------------------------------------------------------------------ loop

    def loop(self) -> None:
        self._query_map(1.0, logging.DEBUG)  # no coordinator yet: the subscription will bring the map
        while not self.stopping:
            # realtime: act on the newest observation, keeping what the others carried
            taken = self.inbox.take(0.2, newest=not self.args.lockstep)
            if taken is None:
                continue
            obs, skipped = taken
            try:
                if self.args.lockstep and self._coordinator_in_step(obs.k):
                    _, missing = self.plans.wait(obs.k - 1)
                    if missing:
                        self.log.warning("no plan %d within %.1f s: acting on the last one", obs.k - 1,
                                         self.plans.timeout)
                    elif not self._map_ready():
                        self.map_late += 1
                        self._wait_map(obs.k, self.plans.timeout)
                self.act(obs, skipped)
            finally:
                self.inbox.done()

    def _coord_participants(self) -> list[str]:
        return ["coordinator"] if self.bus.live("coordinator") else []

    def _coordinator_in_step(self, k: int) -> bool:
        with self._lock:
            plan = self.plan
        # a live coordinator is in step unless its plans are stale (it is catching up after a restart)
        return k > 0 and (plan is None or plan.k >= k - 2) and bool(self.bus.live("coordinator"))

    # ------------------------------------------------------------------ one tick

    def act(self, obs: Observation, skipped: Sequence[Observation] = ()) -> None:
        """One tick on ``obs``; ``skipped`` are older observations not acted on (realtime): their
        detections and measurements are reported with this one, nothing is lost."""
        t0 = time.perf_counter()
        trace.event("act", obs.k)
        changed = False
        for old in skipped:
            changed |= self._update_map(old)
        changed |= self._update_map(obs)
        with self._lock:
            plan = self.plan
        inputs = am.Inputs(
            t=obs.t, pose=tuple(map(float, obs.pose)), vel=tuple(map(float, obs.vel)),  # type: ignore[arg-type]
            scan_angles=np.asarray(obs.scan_angles, dtype=float),
            scan_ranges=np.asarray(obs.scan_ranges, dtype=float),
            neighbours=self._neighbours(obs, plan), assigned=self._assigned(plan), done=self._done,
            map_changed=changed, coverage=self._coverage)
        self.state, dec = am.step(self.state, inputs, self.ctx)
        # the log (and its file) first: a Command k tells the world that Observation k's measurements
        # are held here (until then it sends them again, to a next incarnation if we die), and a
        # restarted coordinator pulls them from the log if our report does not reach it
        measurements = list({m.id: m for ob in (*skipped, obs) for m in ob.measurements}.values())
        with self._lock:
            self.mlog.add(measurements, incarnation=self.incarnation)
        # the command, then the report: the world's barrier waits for the command, while the report is
        # needed only for the next plan; a put wakes the router and the receiver, which can preempt us
        cmd = Command(k=obs.k, robot=self.robot, incarnation=self.incarnation, v=float(dec.v), w=float(dec.w)).encode()
        self.cmd_pub.put(cmd)
        self.cmd_out.sent(obs.k, cmd)
        trace.event("cmd", obs.k)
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
            measurements += [m for m in extra_m if m.id not in seen]
            new_o = new_o + [o for o in extra_o if o.id not in {x.id for x in new_o}]
            new_t = new_t + [t for t in extra_t if t.id not in {x.id for x in new_t}]
        mode = dec.mode if dec.mode in ("explore", "exploit", "idle") else "explore"
        report = Report(k=obs.k, robot=self.robot, incarnation=self.incarnation, pose=obs.pose,
                        vel=obs.vel, mode=mode, distance=self.distance, new_obstacles=new_o,  # type: ignore[arg-type]
                        new_targets=new_t, measurements=measurements, goal=dec.goal).encode()
        self.report_pub.put(report)
        self.report_out.sent(obs.k, report)
        trace.event("report", obs.k)
        # the detections and the pose (the measurements are in already)
        with self._lock:
            self.mlog.add(*fresh, self.incarnation, pose=(obs.k, *map(float, obs.pose)))
        self.ticks += 1
        if self.rec:  # record: after the command and the report are out
            t1 = time.perf_counter()
            self.viz.tick(obs.pose, dec, self.state.tree, self.state.last_expansion if dec.tree_updated else None,
                          k=obs.k, t=obs.t)
            self.t_viz += time.perf_counter() - t1
        self.t_act += time.perf_counter() - t0
        if dec.events:
            self.log.debug("k=%d %s: %s (%.1f ms)", obs.k, dec.mode, "; ".join(dec.events),
                           1e3 * (time.perf_counter() - t0))

    def _update_map(self, obs: Observation) -> bool:
        changed = False
        with self._lock:
            maps, self._maps = self._maps, []
            plan = self.plan
        for m in maps:
            for o in m.obstacles:
                changed |= self.km.add_obstacle(o.id, o.polygon)
        for o in obs.seen_obstacles:
            changed |= self.km.add_obstacle(o.id, o.polygon)
        for t in obs.seen_targets:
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
            with self._lock:
                snap = self.mlog.snapshot(self.incarnation)
            self.log.info("new coordinator: re-reporting %s", self._resending.start(snap))
        return self._resending.chunk()

    def teardown(self) -> None:
        self.inbox.idle(5.0)  # a tick being acted on by a Zenoh thread ends first (the stop is set)
        viz = getattr(self, "viz", None)
        if viz is not None:
            viz.flush()
        if self.ticks:
            self.log.info("%d ticks: %.2f ms per tick (%.0f%% of it Rerun logging), %d tree updates, "
                          "%d plan waits and %d map waits timed out, %d maps came after the observation",
                          self.ticks, 1e3 * self.t_act / self.ticks, 100 * self.t_viz / max(self.t_act, 1e-9),
                          self.state.tree.updates, self.plans.timeouts, self.map_waits, self.map_late)
        if hasattr(self, "mlog"):
            try:
                self.mlog.sync()
            finally:
                self.mlog.close()
        self.plans.close()
        for out in filter(None, (getattr(self, "cmd_out", None), getattr(self, "report_out", None))):
            out.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hysense node agent", description="hysense agent: one robot's planner")
    parser.add_argument("--id", dest="node_id", required=True, help="robot id (0 … N−1)")
    add_node_args(parser)
    ns = parser.parse_args(argv)
    try:
        args = NodeArgs.from_namespace(ns)
    except ValueError as exc:
        parser.error(str(exc))
        return 2
    return profiled(AgentNode(args))

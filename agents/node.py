"""The agent process of one robot: the bus wired to :class:`agents.core.AgentCore`
(``python -m hysense.agents --id I …``).

Loop (lockstep): on ``Observation k`` (and, when a coordinator is owed and in step, ``Plan k−1``,
one declared join (:class:`runtime.join.Join`, exact k) waited on up to world.step_timeout, else the
last plan is used) → ``AgentCore.act`` → publish ``Command k`` (first: the world's join waits for
it), THEN ``AgentCore.report`` → ``Report k``. The plan is the agent's whole input from the
coordinator: it carries the known map and, exploring by frontier, the coverage grid it was made with
whenever they changed (and all of it in the first plan after this agent's token appeared), so
nothing else is waited for. In realtime mode each observation is acted on as it comes, with the
latest plan.

Who acts (docs/INTERNALS.md, "Who acts"; :class:`runtime.lockstep.Sequencer`): in lockstep, an
observation that finds the agent idle and its plan there is acted on at once on the Zenoh thread that
decoded it; one that misses only its plan is acted on by the Zenoh thread that brings it; anything
else (an observation whose plan has not come within 0.2 s, or whose plan names a map that never came
with one), by the loop. One tick is acted on at a time, in order.

Lost messages (runtime/gaps.py): the last Commands and Reports are served by k; a request for one
not sent yet is held until it is, and makes the agent ask for what it misses (``_chase``).

The measurement log (``agents.log``) is written before the command and the report go out, served on
``robot/{id}/log`` and re-reported in full (chunked over the next reports) whenever a new coordinator
incarnation appears.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Sequence

from hysense.agents import frontier
from hysense.agents.core import AgentCore, in_step, newer_plan
from hysense.agents.log import MeasurementLog, log_path
from hysense.agents.viz import AgentViz
from hysense.runtime import keys, trace
from hysense.runtime.bus import Peer
from hysense.runtime.gaps import RoundTrip
from hysense.runtime.join import Join
from hysense.runtime.lockstep import Sequencer
from hysense.runtime.messages import Coverage, Done, Observation, Plan
from hysense.runtime.messages import KnownMap as KnownMapMsg
from hysense.runtime.node import Node, NodeArgs, add_node_args, profiled
from hysense.runtime.repair import Fetcher, Sender, serve


class AgentNode(Node):
    role = "agent"

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        self.robot = int(args.node_id)
        # observations, acted on in order by whichever thread completes their inputs (runtime/lockstep.py)
        self.inbox: Sequencer[Observation] = Sequencer(lambda o: o.k, self._plan_ready, self._act_here,
                                                       lambda: self.args.lockstep and not self.stopping)
        # Plan k−1 of a live coordinator (its timeout is set with the scenario's step timeout)
        self.plans: Join[str, Plan] = Join(self._coord_participants, 0.0, stop=self.stop_event, keep=8)
        self.plan: Plan | None = None
        self._lock = threading.Lock()
        self._maps: list[KnownMapMsg] = []  # the coordinator's maps since the last tick (with its plans)
        self._map_version = -1  # of the newest map received
        self._map_behind = False  # a plan names a map we never got (a plan lost for good): ask coord/map
        self._coverage: frontier.CoverageView | None = None  # the newest coverage grid (with a plan)
        self._done = False
        self._coord_incs: set[int] = set()
        self._presume_coordinator = True  # until a plan wait times out with no coordinator ever seen
        self.core: AgentCore | None = None
        self.map_asks = 0  # plans that named a map this agent never got (then asked coord/map for)
        self.t_act = 0.0  # s spent in act(), recording included
        self.t_viz = 0.0  # s of it spent logging to Rerun

    # ------------------------------------------------------------------ set-up

    def setup(self) -> None:
        sc = self.scenario
        if sc is None:
            raise RuntimeError("the agent needs --scenario")
        path = log_path(self.args.out, self.robot) if self.args.out is not None else None
        mlog = MeasurementLog(self.robot, path)
        if mlog.reloaded:
            self.log.info("reloaded %d logged items from %s", mlog.reloaded, path)
        core = AgentCore(sc, self.robot, self.incarnation, mlog, realtime=not self.args.lockstep)
        if self._coord_incs and core.logged():
            core.request_resend()  # a coordinator was seen before the log was loaded (on_peer runs before setup)
        self.core = core
        self.viz = AgentViz(self.rec, self.robot)
        run = self.run_id
        self.report_pub = self.bus.publisher(keys.report(run, self.robot))
        self.cmd_pub = self.bus.publisher(keys.cmd(run, self.robot))
        self.plans.timeout = float(sc.world.step_timeout)
        self.bus.subscribe(keys.obs(run, self.robot), Observation, self._on_obs)
        self.bus.subscribe(keys.plan(run), Plan, self._on_plan)
        self.bus.subscribe(keys.done(run), Done, self._on_done)
        self.bus.serve(keys.log(run, self.robot), core.snapshot)
        # gap repair (docs/PROTOCOL.md §5): our last Commands and Reports by k; see _chase
        self.fetcher = Fetcher(self.bus, RoundTrip(), timeout=float(sc.world.step_timeout))
        self.cmd_out, self.report_out = (Sender(key, on_held=self._chase) for key in (
            keys.cmd(run, self.robot), keys.report(run, self.robot)))
        cmd_out, report_out = self.cmd_out, self.report_out
        self._repair_q = [serve(self.bus, cmd_out.key, lambda _key: cmd_out),
                          serve(self.bus, report_out.key, lambda _key: report_out)]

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
        return self.plans.complete(k - 1) and not self._map_behind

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
            if newer_plan(self.plan, msg):
                self.plan = msg
            if msg.known_map is not None:
                self._take_map(msg.known_map)
            if msg.coverage is not None and (self._coverage is None or msg.coverage.version >= self._coverage.version):
                self._coverage = frontier.view_of(msg.coverage)
            if msg is self.plan and msg.obstacles_version > self._map_version:
                self._map_behind = True
        trace.event("plan", msg.k)
        self.plans.offer(msg.k, "coordinator", msg)
        self.inbox.kick()

    def _take_map(self, msg: KnownMapMsg) -> None:
        """(Lock held.) A map for the next tick (its obstacles are added then; adding is idempotent)."""
        self._maps.append(msg)
        self._map_version = max(self._map_version, msg.version)
        self._map_behind = False

    def _query_map(self, timeout: float, level: int) -> None:
        """Ask ``coord/map`` for the latched map (and ``coord/coverage`` for the latched grid when
        exploring by frontier) and take what comes (a failure is logged at ``level``): before the
        first plan (a restarted agent), and when a plan names a map that never came with one."""
        asks: list[tuple[str, type[KnownMapMsg] | type[Coverage]]] = [(keys.known_map(self.run_id), KnownMapMsg)]
        if self.core is not None and self.core.by_frontier:
            asks.append((keys.coverage(self.run_id), Coverage))
        for key, cls in asks:
            try:
                for m in self.bus.query(key, cls, timeout=timeout):
                    with self._lock:
                        if isinstance(m, Coverage):
                            if self._coverage is None or m.version > self._coverage.version:
                                self._coverage = frontier.view_of(m)
                        else:
                            self._take_map(m)
            except Exception as exc:
                self.log.log(level, "%s query: %s", key, exc)

    def _on_done(self, key: str, msg: Done) -> None:
        self._done = True

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "coordinator" and alive and peer.incarnation not in self._coord_incs:
            first = not self._coord_incs
            self._coord_incs.add(peer.incarnation)
            core = self.core  # (None: before setup, which then looks at _coord_incs)
            if core is not None and (not first or core.logged()):
                core.request_resend()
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
                        if not self._coord_incs:
                            self._presume_coordinator = False
                if self._map_behind:  # (a plan lost for good: never in a run without faults)
                    self.map_asks += 1
                    self.log.warning("tick %d: the plan names map version %d, not received: asking for it",
                                     obs.k, self.plan.obstacles_version if self.plan is not None else -1)
                    self._query_map(self.plans.timeout, logging.WARNING)
                self.act(obs, skipped)
            finally:
                self.inbox.done()

    def _coordinator_owed(self) -> bool:
        """Is a coordinator to plan for us? Its token is live, or none has been seen yet: the world
        ticks only once *it* sees one, and under load this process's liveliness handler can lag
        behind that (a lockstep tick acted on without its plan parts from the run's one trajectory,
        and agents that ran ahead of their coordinator stay ahead). A plan wait that times out
        before any coordinator was seen ends the presumption (a world that started without one)."""
        return bool(self.bus.live("coordinator")) or (not self._coord_incs and self._presume_coordinator)

    def _coord_participants(self) -> list[str]:
        return ["coordinator"] if self._coordinator_owed() else []

    def _coordinator_in_step(self, k: int) -> bool:
        with self._lock:
            plan = self.plan
        return in_step(k, plan, self._coordinator_owed())

    # ------------------------------------------------------------------ one tick

    def act(self, obs: Observation, skipped: Sequence[Observation] = ()) -> None:
        """One tick on ``obs`` (``AgentCore.act``, then ``report``); ``skipped``: older observations
        not acted on (realtime), reported with this one."""
        core = self.core
        assert core is not None
        t0 = time.perf_counter()
        trace.event("act", obs.k)
        with self._lock:
            plan, maps, self._maps, coverage = self.plan, self._maps, [], self._coverage
        # the command, then the report: the world's barrier waits for the command, while the report is
        # needed only for the next plan; a put wakes the router and the receiver, which can preempt us
        cmd = core.act(obs, plan, maps, coverage, self._done, skipped).encode()
        self.cmd_pub.put(cmd)
        self.cmd_out.sent(obs.k, cmd)
        trace.event("cmd", obs.k)
        report = core.report().encode()
        self.report_pub.put(report)
        self.report_out.sent(obs.k, report)
        trace.event("report", obs.k)
        if self.rec:  # record: after the command and the report are out
            t1 = time.perf_counter()
            core.record(self.viz)
            self.t_viz += time.perf_counter() - t1
        self.t_act += time.perf_counter() - t0
        dec = core.last_decision
        if dec is not None and dec.events:
            self.log.debug("k=%d %s: %s (%.1f ms)", obs.k, dec.mode, "; ".join(dec.events),
                           1e3 * (time.perf_counter() - t0))

    def teardown(self) -> None:
        self.inbox.idle(5.0)  # a tick being acted on by a Zenoh thread ends first (the stop is set)
        viz = getattr(self, "viz", None)
        if viz is not None:
            viz.flush()
        core = self.core
        if core is not None and core.ticks:
            self.log.info("%d ticks: %.2f ms per tick (%.0f%% of it Rerun logging), %d tree updates, "
                          "%d plan waits timed out, %d maps asked for",
                          core.ticks, 1e3 * self.t_act / core.ticks, 100 * self.t_viz / max(self.t_act, 1e-9),
                          core.state.tree.updates, self.plans.timeouts, self.map_asks)
        if core is not None:
            try:
                core.mlog.sync()
            finally:
                core.mlog.close()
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

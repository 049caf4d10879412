"""The coordinator process: the bus wired to :class:`coordinator.core.Coordinator`.

Inputs (Zenoh threads only enqueue; the node's loop does the work):

- ``robot/*/report`` → one :class:`runtime.join.Join` that holds each report once: in lockstep it
  counts who delivered k (exact), and every report it got, late or not, is drained into the core
  (so none is lost);
- ``world/tick`` → :class:`runtime.lockstep.Ticks`: the tick to plan for, who was live at each;
- liveliness (:class:`runtime.lockstep.Peers`): agents joining (a first start, or a new incarnation:
  its log is pulled) and vanishing (its assignments go to the others at the next plan).

Each step k (lockstep: k by k, never skipping one, since the agents wait for Plan k−1, starting from
the earliest report held; realtime: the newest tick):

1. lockstep: wait for ``Report k`` of every agent live in the world at tick k
   (``Tick.robots_live``) and not seen to go (``_reporters``: a token not seen yet is no death), up
   to world.step_timeout (then go on without the missing ones, with a warning); realtime: no wait;
2. merge liveliness changes and every queued report; pull the log of an agent whose k jumped (a lost
   report), that just joined, or whose incarnation's log was not pulled yet (its first report came
   before its token);
3. publish ``Plan k`` (every tick; its version bumps on change), ``KnownMap`` on ``coord/map`` when it
   changed, ``Done`` on ``coord/done`` (three times 0.2 s apart, then kept available by query), and
   log to Rerun.

``Status`` goes out on ``coord/status`` about twice per second of wall time. At start (so after a
restart too) the node pulls every live agent's measurement log and rebuilds its state from it; the
log of an agent that is not live (dead, or not back yet) is read from its file in ``DIR/state`` when
that file is on this host, at start and whenever an agent's token vanishes, so what a dead agent
logged and never reported is fused even if it never comes back.
Queryables: ``coord/map`` (latched map), ``coord/plan`` (latest plan), ``coord/done`` (once done) and
``coord/state`` (``CoordState``: fused ids, beliefs, refusion error, for the end-of-run audit; its k
is the last tick planned, every report up to it merged). Until Done it reads the core as it stands
and merges nothing, so a query never changes what the loop merges when; once Done is out it merges
the reports already queued before it answers.
"""

from __future__ import annotations

import argparse
import functools
import queue
import threading
import time
from collections.abc import Sequence

import msgspec

from hysense.coordinator.core import Coordinator
from hysense.coordinator.viz import CoordViz
from hysense.runtime import keys, trace
from hysense.runtime.agentlog import log_path as agent_log_path
from hysense.runtime.agentlog import merged, scan_agent_log
from hysense.runtime.bus import Peer, RateLimitedLog
from hysense.runtime.gaps import GapRepair, RoundTrip
from hysense.runtime.join import Join
from hysense.runtime.lockstep import Peers, Ticks
from hysense.runtime.messages import AgentLog, Coverage, KnownMap, Plan, Report, Tick
from hysense.runtime.node import Node, NodeArgs, parse_node_args, profiled
from hysense.runtime.repair import Fetcher, Sender, serve
from hysense.runtime.scenario import Scenario

STATUS_PERIOD = 0.5  # s of wall time between Status messages
DONE_REPEATS = 3  # Done is published this many times (and stays available by query) ...
DONE_SPACING = 0.2  # ... this many seconds of wall time apart
LOG_TIMEOUT = 2.0  # s to wait for an agent's log


class CoordinatorNode(Node):
    role = "coordinator"

    # ------------------------------------------------------------------ set-up

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        # what the Zenoh handlers touch exists before the bus opens (on_peer runs before setup())
        self._run: str = args.run
        self.lockstep = args.lockstep
        self.agents: Peers[int] = Peers()
        self.ticks = Ticks()
        # every report, held once until merged; lockstep waits for Report k of every agent not seen
        # to go and live at tick k (timeout and repair are set in setup); a new incarnation's report for
        # the same k replaces its predecessor's
        self.reports: Join[int, Report] = Join(self._reporters, 0.0, stop=self.stop_event, held=True,
                                               policy="exact" if self.lockstep else "latest",
                                               supersedes=lambda old, new: new.incarnation > old.incarnation)
        self.peers: queue.SimpleQueue[tuple[Peer, bool]] = queue.SimpleQueue()
        self._gaps: set[int] = set()  # robots whose reports jumped in k: their logs are to be pulled
        self._pulled: dict[int, int] = {}  # robot → the newest incarnation whose log was pulled
        self._planned = -1  # the last tick a plan was published for

    def setup(self) -> None:
        if self.scenario is None:
            raise RuntimeError("the coordinator needs --scenario")
        self.core = self.make_core(self.scenario)
        self.step_timeout = float(self.scenario.world.step_timeout)
        self._lock = threading.Lock()  # guards self.core between the loop and the state queryable
        self._plan_bytes: bytes | None = None
        self._map_msg = self.core.known_map()
        self._map_bytes: bytes = self._map_msg.encode()
        self._frontier = self.scenario.planner.explore == "frontier"  # (then plans carry the coverage grid)
        self._send_whole = False  # an agent joined: the next plan carries the whole map (and grid)
        self._done_bytes: bytes | None = None
        self._done_sent = 0
        self._done_last = -float("inf")
        self._ratelog = RateLimitedLog(self.log, period=5.0)
        self.viz = CoordViz(self.rec, self.core)
        run = self._run
        self.bus.subscribe(keys.report(run, "*"), Report, self._on_report)
        self.bus.subscribe(keys.tick(run), Tick, self._on_tick)
        self.bus.serve(keys.known_map(run), lambda: self._map_bytes)
        # gap repair (runtime/gaps.py): a missing Report k is asked of its agent once the others are
        # in; plans are served by k (an agent asks for a lost one), and without k the latest
        self.timer = RoundTrip()
        self.fetcher = Fetcher(self.bus, self.timer, timeout=self.step_timeout)
        self.reports.repair = GapRepair(self.timer, lambda r, k: self.fetcher.fetch(
            keys.report(run, r), k, Report.decode, self._on_report), sent=self._ticked_past)
        self.reports.timeout = self.step_timeout
        self.plan_out = Sender(keys.plan(run), keep=4)
        self._plan_q = serve(self.bus, keys.plan(run), lambda _key: self.plan_out, latest=lambda: self._plan_bytes)
        self.bus.serve(keys.done(run), lambda: self._done_bytes)
        self.bus.serve(keys.coord_state(run), self._serve_state)
        self.pub_plan = self.bus.publisher(keys.plan(run))
        self.pub_map = self.bus.publisher(keys.known_map(run))
        # the coverage grid: latched on coord/coverage, sent after the plan that names its version
        self._cov_msg = self.core.coverage_message(0)
        self._cov_bytes: bytes = self._cov_msg.encode()
        self.pub_cov = self.bus.publisher(keys.coverage(run))
        self.bus.serve(keys.coverage(run), lambda: self._cov_bytes)
        self.pub_done = self.bus.publisher(keys.done(run))
        self.pub_status = self.bus.publisher(keys.status(run), block=False)
        # recover before the token is declared: the world does not tick until the coordinator is
        # ready, and a restarted coordinator rejoins with its beliefs rebuilt
        self.recover()

    def make_core(self, sc: Scenario) -> Coordinator:
        """The pure core this shell wires to the bus (bench/bench_floor.py gives it a null one)."""
        return Coordinator(sc, self.incarnation)

    # ------------------------------------------------------------------ handlers (Zenoh threads)

    def _on_report(self, key: str, rep: Report) -> None:
        if keys.robot_of(self._run, key) != rep.robot:
            self._ratelog(30, "report-key", "report for robot %d on key %s ignored", rep.robot, key)
            return
        self.reports.offer(rep.k, rep.robot, rep)

    def _on_tick(self, key: str, tick: Tick) -> None:
        self.ticks.offer(tick.k, tick.robots_live)
        self.reports.poke()  # a barrier still waiting for Report k−1 asks for it now (_ticked_past)

    def _ticked_past(self, k: int) -> frozenset[int]:
        """Robots that sent Command k, so Report k too: the world ticked k+1 with them live (it waits
        for their commands, unless its step timeout passes, and an agent reports right after it commands)."""
        return self.ticks.live_at(k + 1) or frozenset()

    def _reporters(self) -> frozenset[int]:
        """Agents that may owe a report: every robot not seen to go (runtime.lockstep.Peers.not_gone)."""
        n = self.scenario.robots.count if self.scenario is not None else 0
        return self.agents.not_gone(range(n)) | self.agents.live()

    def _reporting_at(self, k: int) -> frozenset[int]:
        """Who owes Report k (with :meth:`_reporters`): the robots live in the world at tick k
        (``Tick.robots_live``), or, before that Tick is known here, those whose token we see."""
        at = self.ticks.live_at(k)
        return self.agents.live() if at is None else frozenset(at)

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role != "agent":
            return
        try:
            rid = int(peer.id)
        except ValueError:
            return
        self.agents.update(rid, peer.incarnation, alive)
        self.peers.put((peer, alive))
        self.reports.poke()

    def _serve_state(self) -> bytes:
        """CoordState. While the mission runs, the core as it stands (read under the lock, so between
        two of the loop's changes), nothing merged: a query is a read, and merging queued reports
        here, on Zenoh's thread, would change the order the loop merges them in, and with it the bits
        of a lockstep run. Once Done is out, the reports already queued are merged first (nothing is
        planned any more, and an end-of-run audit should not count a measurement that is here but not
        yet fused as lost); gaps found are left to the loop."""
        with self._lock:
            if self._done_bytes is not None:
                self._merge_reports()
            # k = the last tick planned: every Report up to it was waited for (lockstep) and merged
            return self.core.state(max(self._planned, 0)).encode()

    def _merge_reports(self, upto: int | None = None) -> None:
        """Merge every queued report (with ``upto``: of k ≤ upto) into the core (caller holds
        self._lock); remember gaps.

        In (k, robot) order (the join holds one per (k, robot)), not in order of arrival, which
        depends on timing: the merge order decides the registry's order of new objects and the order
        in which log-likelihoods are summed (floating-point addition does not associate:
        tests/test_coord_core.py shows the bits differ), so the same lockstep run could classify a
        target a tick apart. For the same reason a lockstep step merges nothing of a later k: the
        reports of tick k can arrive before Tick k itself (the world sends the observations first),
        and merged while the loop waits for that Tick they would go in before the rest of tick k's,
        in an order set by timing."""
        for rep in self.reports.drain(upto):  # (in (k, robot) order)
            if self.core.on_report(rep):
                self._gaps.add(rep.robot)

    # ------------------------------------------------------------------ helpers

    def pull_log(self, robot: int, recovery: bool) -> int:
        """Query ``robot/{id}/log`` and merge it (under the lock). Returns measurements new to us."""
        try:
            logs = self.bus.query(keys.log(self._run, robot), AgentLog, timeout=LOG_TIMEOUT)
        except Exception as exc:
            self.log.warning("log of robot %d: query failed: %s", robot, exc)
            return 0
        n = 0
        with self._lock:
            for lg in logs:
                if lg.robot == robot:
                    n += self.core.on_log(lg, recovery=recovery)
                    self._pulled[robot] = max(self._pulled.get(robot, -1), lg.incarnation)
        if not logs:
            self.log.warning("log of robot %d: no reply within %.1f s", robot, LOG_TIMEOUT)
            with self._lock:  # not asked again for this incarnation (a join or a gap asks again)
                inc = self.agents.newest(robot)
                if inc is not None:
                    self._pulled[robot] = max(self._pulled.get(robot, -1), inc)
        return n

    def read_dead_log(self, robot: int) -> int:
        """Merge what agent ``robot`` persisted (``DIR/state/agent-{id}.msgpack``, when that file is on
        this host) while no incarnation of it is live: a measurement it logged and had not reported
        when it died is then not lost, even if it never comes back, or comes back after the mission.
        Returns measurements new to us."""
        if self.args.out is None:
            return 0
        path = agent_log_path(self.args.out, robot)
        try:
            data = path.read_bytes()
        except OSError:
            return 0
        scan = scan_agent_log(data)
        if scan.dropped_bytes:
            self.log.warning("%s: %d byte(s) dropped (%d of a cut tail, %d corrupt)", path, scan.dropped_bytes,
                             scan.cut_tail, scan.corrupt_bytes)
        lg = merged(scan.records, robot)
        if lg is None:
            return 0
        with self._lock:
            if robot in self.agents.live():  # it came back meanwhile: its log is pulled from it
                return 0
            return self.core.on_log(lg, recovery=True)

    def _absorb_inputs(self, upto: int | None = None) -> None:
        """Liveliness changes, then every queued report (with ``upto``: of k ≤ upto; lockstep,
        :meth:`_merge_reports`); logs pulled for joins and gaps."""
        joins: set[int] = set()
        gone: set[int] = set()
        while True:
            try:
                peer, alive = self.peers.get_nowait()
            except queue.Empty:
                break
            try:
                rid = int(peer.id)
            except ValueError:
                continue
            with self._lock:
                if alive:
                    known = self.core.robots.get(rid)
                    if known is None or peer.incarnation > known.incarnation or not known.live \
                            or peer.incarnation > self._pulled.get(rid, -1):
                        joins.add(rid)
                    self.core.on_robot_joined(rid, peer.incarnation)
                elif rid not in self.agents.live():
                    self.core.on_robot_lost(rid, peer.incarnation)
                    gone.add(rid)
        with self._lock:
            self._merge_reports(upto)
            gaps, self._gaps = self._gaps, set()
            # an incarnation whose log was never pulled (its first report came before its token: the
            # join above did not see it as new), for whatever its predecessor logged and did not report
            live = self.agents.live()
            joins |= {rid for rid, r in self.core.robots.items()
                      if rid in live and r.incarnation > self._pulled.get(rid, -1)}
        if joins:
            self._send_whole = True
        for rid in sorted(joins):  # a new agent, or a new incarnation: rebuild from its log
            self.pull_log(rid, recovery=True)
        for rid in sorted(gaps - joins):  # a lost report: repair from the log
            self.pull_log(rid, recovery=False)
        for rid in sorted(gone - joins):  # an agent that died: what it persisted and did not report
            self.read_dead_log(rid)

    # ------------------------------------------------------------------ the loop

    def recover(self) -> None:
        """Pull every live agent's log and rebuild (a first start finds them empty or absent)."""
        agents = sorted(self.agents.live())
        total = 0
        for rid in agents:
            total += self.pull_log(rid, recovery=True)
        assert self.scenario is not None  # setup() refuses to start without one
        for rid in range(self.scenario.robots.count):  # the dead ones: what they persisted, if it is here
            if rid not in agents:
                total += self.read_dead_log(rid)
        with self._lock:
            for rid in agents:
                inc = self.agents.newest(rid)
                if inc is not None:
                    self.core.on_robot_joined(rid, inc)
            self._map_msg = self.core.known_map()
            self._map_bytes = self._map_msg.encode()
        self.log.info("recovery: %d measurement(s) from %d agent log(s)", total, len(agents))

    def loop(self) -> None:
        self.pub_map.put(self._map_bytes)
        last_k = -1
        map_version = self.core.reg.map_version
        cov_version = 0
        self.pub_cov.put(self._cov_bytes)
        last_status = 0.0
        while not self.stopping:
            newest = self.ticks.wait_newer(last_k, 0.1)  # (None after a short wait: Status goes on)
            now = time.monotonic()
            if newest is None:
                self._absorb_inputs(last_k if self.lockstep else None)
                if now - last_status >= STATUS_PERIOD:
                    last_status = now
                    with self._lock:
                        self.pub_status.put(self.core.status(max(self.core.k, 0)))
                self._repeat_done(now)
                continue
            k = newest
            if self.lockstep:
                # never skip a step in lockstep: the agents wait for Plan k-1 before Report k, so the
                # newest Tick may already be ahead of the plan we owe. The first step is the earliest
                # report held (all of them from k = 0 on a first start: the world waits for our token).
                # An agent that was away at tick k (e.g. behind a cut link) got no Observation k: it owes nothing.
                k = self.reports.step_after(last_k, newest)
                _, missing = self.reports.wait(k, at=functools.partial(self._reporting_at, k))
                trace.event("reports", k)
                if missing and not self.stopping:
                    self._ratelog(30, "missing", "tick %d: no report from robot(s) %s within %.1f s; "
                                  "going on without", k, sorted(missing), self.step_timeout)
            self._absorb_inputs(k if self.lockstep else None)
            with self._lock:
                plan = self.core.make_plan(k)
                done = self.core.done(k)
                events = self.core.drain_events()
                new_map = self.core.reg.map_version != map_version
                if new_map:
                    map_version = self.core.reg.map_version
                    self._map_msg = self.core.known_map()
                    self._map_bytes = self._map_msg.encode()
                status = self.core.status(k) if now - last_status >= STATUS_PERIOD else None
                fresh_cov = self.core.coverage.version != cov_version
                cov_msg = self.core.coverage_message(k) if fresh_cov else None
                cov_bytes = cov_msg.encode() if cov_msg is not None else None
                cov_version = self.core.coverage.version
                if cov_msg is not None:
                    self._cov_msg = cov_msg
                # the plan carries what an agent needs with it: the map and the coverage grid it was
                # made with, when they changed (and all of it in a first plan or after an agent joined)
                whole, self._send_whole = self._send_whole or last_k < 0, False
                sent = plan_with(plan, self._map_msg if new_map or whole else None,
                                 self._cov_msg if self._frontier and (fresh_cov or whole) else None)
            self._plan_bytes = sent.encode()
            self.pub_plan.put(self._plan_bytes)
            self.plan_out.sent(k, self._plan_bytes)
            trace.event("plan", k)
            if new_map:
                self.pub_map.put(self._map_bytes)
            if cov_bytes is not None and cov_msg is not None:
                self._cov_bytes = cov_bytes
                self.pub_cov.put(cov_bytes)
                self.viz.coverage(cov_msg)  # record
            if done is not None and self._done_bytes is None:
                self._done_bytes = done.encode()
            self._repeat_done(now)
            if status is not None:
                last_status = now
                self.pub_status.put(status)
            for e in events:
                level = {"warn": 30, "debug": 10}.get(e.level, 20)
                self.log.log(level, "k=%d %s", e.k, e.text)
            self.viz.log_tick(k, plan, events)  # record
            last_k = self._planned = k

    def _repeat_done(self, now: float) -> None:
        """Publish Done (once known) DONE_REPEATS times, DONE_SPACING apart."""
        if self._done_bytes is None or self._done_sent >= DONE_REPEATS or now - self._done_last < DONE_SPACING:
            return
        self.pub_done.put(self._done_bytes)
        self._done_sent += 1
        self._done_last = now

    def teardown(self) -> None:
        core = getattr(self, "core", None)
        if core is None:
            return
        self.reports.close()
        self.plan_out.close()
        self.viz.flush()
        with self._lock:
            st = core.status(max(core.k, 0))
            err = core.reg.refusion_error()
        try:
            self.pub_status.put(st)
        except Exception as exc:
            self.log.debug("final status: %s", exc)
        self.log.info("final: k=%d, %d/%d classified, %d fused (%d recovered, %d repaired, %d taken after Done "
                      "left out), refusion error %.2g; %d report(s) asked for (%d answered, round trip %.2f ms)",
                      core.k, st.classified, st.goal, len(core.reg.measurements), core.recovered_from,
                      core.repaired, len(core.after_done), err, self.fetcher.sent, self.fetcher.replies,
                      1e3 * self.timer.srtt)


def plan_with(plan: Plan, known_map: KnownMap | None, coverage: Coverage | None) -> Plan:
    """``plan`` carrying the map and the coverage grid it was made with (None: unchanged since the
    previous plan, which carried them): an agent's whole input from the coordinator in one message."""
    if known_map is None and coverage is None:
        return plan
    return msgspec.structs.replace(plan, known_map=known_map, coverage=coverage)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_node_args(argv, prog="hysense node coordinator",
                           description="The hysense coordinator: fusion, information value, assignment.")
    return profiled(CoordinatorNode(args, argparse.Namespace()))

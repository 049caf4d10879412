"""The coordinator process: the bus wired to :class:`coordinator.core.Coordinator`.

Zenoh threads only enqueue (reports into a held :class:`runtime.join.Join`, ticks into ``Ticks``,
tokens into ``Peers`` and a queue). The loop steps k by k in lockstep (realtime: on the newest
tick): it waits for Report k of the agents that owe it (:meth:`CoordinatorNode._await_reports`),
hands tokens and reports to :class:`coordinator.recovery.Intake` (which reads the logs they call
for) and puts what :class:`coordinator.step.PlanOut` makes of step k. docs/INTERNALS.md ("One
lockstep tick", "Lockstep") and docs/PROTOCOL.md (§4, §5) state the order, recovery and queryables.
"""

from __future__ import annotations

import argparse
import functools
import queue
import threading
import time
from collections.abc import Sequence

from hysense.coordinator.core import Coordinator
from hysense.coordinator.recovery import Intake
from hysense.coordinator.step import PlanOut, Repeats, StepOut, summary
from hysense.coordinator.viz import CoordViz
from hysense.runtime import keys, trace
from hysense.runtime.bus import Peer, RateLimitedLog
from hysense.runtime.gaps import GapRepair, RoundTrip
from hysense.runtime.join import Join
from hysense.runtime.lockstep import PLAN_LAG, Peers, Ticks
from hysense.runtime.messages import AgentLog, Report, Tick
from hysense.runtime.node import Node, NodeArgs, parse_node_args, profiled
from hysense.runtime.repair import Fetcher, Sender, serve
from hysense.runtime.scenario import Scenario

STATUS_PERIOD = 0.5  # s of wall time between Status messages
DONE_REPEATS, DONE_SPACING = 3, 0.2  # Done is put this many times, this many s of wall time apart
LOG_TIMEOUT = 2.0  # s to wait for an agent's log


class CoordinatorNode(Node):
    role = "coordinator"

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        # what the Zenoh handlers touch exists before the bus opens (on_peer runs before setup())
        self._run: str = args.run
        self.agents: Peers[int] = Peers()
        self.ticks = Ticks()
        # every report, held once until merged; a new incarnation's for the same k replaces its predecessor's
        self.reports: Join[int, Report] = Join(self._owe_now, 0.0, stop=self.stop_event, held=True,
                                               policy="exact" if args.lockstep else "latest",
                                               supersedes=lambda old, new: new.incarnation > old.incarnation)
        self.peers: queue.SimpleQueue[tuple[int, int, bool]] = queue.SimpleQueue()  # (robot, incarnation, alive)
        self._planned = -1  # the last tick a plan was published for

    def setup(self) -> None:
        if self.scenario is None:
            raise RuntimeError("the coordinator needs --scenario")
        sc, run, bus = self.scenario, self._run, self.bus
        self.core = self.make_core(sc)
        self._lock = threading.Lock()  # guards the core between the loop and the state queryable
        self.intake = Intake(self.core, self.agents, lambda r: bus.query(keys.log(run, r), AgentLog, LOG_TIMEOUT),
                             self.args.out, self._lock, self.log)
        self.out = PlanOut(self.core, frontier=sc.planner.explore == "frontier")
        self.done = Repeats(DONE_REPEATS, DONE_SPACING)
        self.step_timeout = float(sc.world.step_timeout)
        self._plan_bytes: bytes | None = None
        self._ratelog = RateLimitedLog(self.log, period=5.0)
        self.viz = CoordViz(self.rec, self.core)
        bus.subscribe(keys.report(run, "*"), Report, self._on_report)
        bus.subscribe(keys.tick(run), Tick, self._on_tick)
        # gap repair (runtime/gaps.py): a missing Report k is asked of its agent once the others are in,
        # at once if it was sent: its agent sent Command k (then Report k), the world ticked k+1 with it live
        self.timer = RoundTrip()
        self.fetcher = Fetcher(bus, self.timer, timeout=self.step_timeout)
        self.reports.repair = GapRepair(self.timer, lambda r, k: self.fetcher.fetch(
            keys.report(run, r), k, Report.decode, self._on_report),
            sent=lambda k: self.ticks.live_at(k + 1) or frozenset())
        self.reports.timeout = self.step_timeout
        # plans are served by k (an agent asks for a lost one), and without k the latest
        self.plan_out = Sender(keys.plan(run), keep=4)
        self._plan_q = serve(bus, keys.plan(run), lambda _key: self.plan_out, latest=lambda: self._plan_bytes)
        bus.serve(keys.known_map(run), lambda: self.out.map_msg)  # (the latest map and grid)
        bus.serve(keys.coverage(run), lambda: self.out.cov_msg)
        bus.serve(keys.done(run), lambda: self.done.payload)
        bus.serve(keys.coord_state(run), self._serve_state)
        self.pub_plan, self.pub_map, self.pub_cov, self.pub_done = (
            bus.publisher(key) for key in (keys.plan(run), keys.known_map(run), keys.coverage(run), keys.done(run)))
        self.pub_status = bus.publisher(keys.status(run), block=False)
        # recover before the token is declared: the world does not tick until the coordinator is
        # ready, and a restarted coordinator rejoins with its beliefs rebuilt
        total, logs = self.intake.recover(sc.robots.count)
        with self._lock:
            self.out.refresh_map()
        self.log.info("recovery: %d measurement(s) from %d agent log(s)", total, logs)

    def make_core(self, sc: Scenario) -> Coordinator:
        """The pure core this shell wires to the bus (bench/bench_floor.py gives it a null one)."""
        return Coordinator(sc, self.incarnation)

    # handlers (Zenoh threads)
    def _on_report(self, key: str, rep: Report) -> None:
        if keys.robot_of(self._run, key) != rep.robot:
            self._ratelog(30, "report-key", "report for robot %d on key %s ignored", rep.robot, key)
            return
        self.reports.offer(rep.k, rep.robot, rep)

    def _on_tick(self, key: str, tick: Tick) -> None:
        self.ticks.offer(tick.k, tick.robots_live)
        self.reports.poke()  # a barrier still waiting for Report k−1 asks for it now (its repair's sent=)

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "agent" and peer.id.isdecimal():
            self.agents.update(int(peer.id), peer.incarnation, alive)
            self.peers.put((int(peer.id), peer.incarnation, alive))
            self.reports.poke()

    def _serve_state(self) -> bytes:
        """CoordState, a read: until Done the core as it stands, nothing merged (a merge on Zenoh's thread
        would change the loop's merge order, and a lockstep run's bits); once Done is out, queued reports first."""
        with self._lock:
            if self.done.payload is not None:
                self.intake.merge(self.reports.drain())  # (gaps found are left to the loop)
            return self.core.state(max(self._planned, 0)).encode()

    # ------------------------------------------------------------------ who owes Report k (only here)

    def _owe_now(self) -> frozenset[int]:
        """The report join's participants: every robot not seen to go (a token not seen yet is no death:
        docs/PROTOCOL.md §5)."""
        return self.agents.not_gone(range(self.scenario.robots.count if self.scenario else 0)) | self.agents.live()

    def _owe_at(self, k: int) -> frozenset[int]:
        """Live in the world at tick k (``Tick.robots_live``), or, before that Tick is here, our tokens."""
        at = self.ticks.live_at(k)
        return self.agents.live() if at is None else frozenset(at)

    def _await_reports(self, last_k: int, newest: int) -> int:
        """Lockstep: the step k after ``last_k`` (none skipped: the agents wait for Plan k−1; a restart's
        first is the earliest report held), once Report k of the agents that owe it (:meth:`_owe_now`
        and :meth:`_owe_at`) is in, or the step timeout passed without some."""
        k = self.reports.step_after(last_k, newest, lag=PLAN_LAG)  # (behind by more: nobody waits on us)
        at = functools.partial(self._owe_at, k)
        got, missing = self.reports.wait(k, at=at)
        owed = at()
        if not missing and not self.stopping and not got.keys() >= owed and self._all_gone(owed):
            got, missing = self.reports.wait(k, at=at)  # every one owed vanished: an outage, not deaths
        trace.event("reports", k)
        if missing and not self.stopping:
            self._ratelog(30, "missing", "tick %d: no report from robot(s) %s within %.1f s; going on without",
                          k, sorted(missing), self.step_timeout)
        return k

    def _all_gone(self, robots: frozenset[int]) -> bool:
        """``robots`` (not empty) and no agent at all is live: an outage, or all of them dead. Waits
        through an outage (:meth:`through_outage`); True if they are back."""
        if not robots or self.agents.live():
            return False
        return self.through_outage(lambda peers: {str(r) for r in robots} <= {p.id for p in peers if p.role == "agent"})

    def loop(self) -> None:
        self.pub_map.put(self.out.map_msg)
        self.pub_cov.put(self.out.cov_msg)
        last_k, last_status = -1, 0.0
        while not self.stopping:
            newest = self.ticks.wait_newer(last_k, 0.1)  # (None after a short wait: Status goes on)
            now = time.monotonic()
            status_due = now - last_status >= STATUS_PERIOD
            last_status = now if status_due else last_status
            k = self._await_reports(last_k, newest) if newest is not None and self.args.lockstep else newest
            # tokens, the reports (lockstep: none of a later tick, which can beat its Tick), their logs;
            # lockstep: every agent's token vanishing at once is waited through, not taken for deaths
            upto = (last_k if k is None else k) if self.args.lockstep else None
            if self.args.lockstep and not self.agents.live():
                with self._lock:
                    expected = frozenset(rid for rid, r in self.core.robots.items() if r.live)
                self._all_gone(expected)
            if self.intake.absorb(self.peers, functools.partial(self.reports.drain, upto)).joins:
                self.out.joined()
            with self._lock:
                step = self.out.step(k) if k is not None else None
                status = self.core.status(max(self.core.k, 0) if k is None else k) if status_due else None
            if step is not None:
                self._send(step)
                last_k = self._planned = step.k
            if status is not None:
                self.pub_status.put(status)
            if (done := self.done.due(now)) is not None:
                self.pub_done.put(done)

    def _send(self, step: StepOut) -> None:
        """Plan k (and the latched map and grid when they changed), Done once known, the events, records."""
        self._plan_bytes = step.sent.encode()
        self.pub_plan.put(self._plan_bytes)
        self.plan_out.sent(step.k, self._plan_bytes)
        trace.event("plan", step.k)
        if step.known_map is not None:
            self.pub_map.put(step.known_map)
        if step.coverage is not None:
            self.pub_cov.put(step.coverage)
            self.viz.coverage(step.coverage)  # record
        if step.done is not None:
            self.done.hold(step.done)
        for e in step.events:
            self.log.log({"warn": 30, "debug": 10}.get(e.level, 20), "k=%d %s", e.k, e.text)
        self.viz.log_tick(step.k, step.plan, step.events)  # record

    def teardown(self) -> None:
        if getattr(self, "core", None) is None:
            return
        self.reports.close()
        self.plan_out.close()
        self.viz.flush()
        with self._lock:
            st, line = summary(self.core, self.fetcher.sent, self.fetcher.replies, self.timer.srtt)
        try:
            self.pub_status.put(st)
        except Exception as exc:
            self.log.debug("final status: %s", exc)
        self.log.info("%s", line)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_node_args(argv, prog="hysense node coordinator",
                           description="The hysense coordinator: fusion, information value, assignment.")
    return profiled(CoordinatorNode(args, argparse.Namespace()))

"""The agent process of one robot: the bus wired to :class:`agents.core.AgentCore`
(``python -m hysense.agents --id I …``). Lockstep: Observation k, and Plan k−1 while a coordinator is
live and in step (a :class:`runtime.join.Join`, waited on up to world.step_timeout, else the last plan
is used), → ``Command k`` (first: the world's barrier waits for it), then ``Report k``; realtime: each
observation is acted on as it comes, with the latest plan. Who acts on a tick (a Zenoh thread or the
loop) is the :class:`runtime.lockstep.Sequencer`'s; docs/INTERNALS.md, "Lockstep", has the rest.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence

from hysense.agents.core import AgentCore
from hysense.agents.inputs import CoordInputs, ShellStats
from hysense.agents.log import MeasurementLog, log_path
from hysense.agents.viz import AgentViz
from hysense.runtime import keys, trace
from hysense.runtime.bus import Peer
from hysense.runtime.gaps import RoundTrip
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
        self.inputs = CoordInputs(lambda: bool(self.bus.live("coordinator")), stop=self.stop_event)
        # observations, acted on in order by whichever thread completes their inputs (runtime/lockstep.py)
        self.inbox: Sequencer[Observation] = Sequencer(
            lambda o: o.k, self.inputs.ready, self.profiled_callback(self._act_here),
            lambda: self.args.lockstep and not self.stopping)
        self._done = False
        self.core: AgentCore | None = None
        self.stats = ShellStats()
        self.viz: AgentViz | None = None

    def setup(self) -> None:
        sc = self.scenario
        if sc is None:
            raise RuntimeError("the agent needs --scenario")
        path = log_path(self.args.out, self.robot) if self.args.out is not None else None
        mlog = MeasurementLog(self.robot, path)
        if mlog.reloaded:
            self.log.info("reloaded %d logged items from %s", mlog.reloaded, path)
        core = AgentCore(sc, self.robot, self.incarnation, mlog, realtime=not self.args.lockstep)
        if self.inputs.coordinators:  # a coordinator was seen before the log was loaded (on_peer runs first)
            core.coordinator_appeared(first=True)
        self.core = core
        self.viz = AgentViz(self.rec, self.robot)
        run = self.run_id
        self.report_pub = self.bus.publisher(keys.report(run, self.robot))
        self.cmd_pub = self.bus.publisher(keys.cmd(run, self.robot))
        self.inputs.plans.timeout = float(sc.world.step_timeout)
        self.bus.subscribe(keys.obs(run, self.robot), Observation, self._on_obs)
        self.bus.subscribe(keys.plan(run), Plan, self._on_plan)
        self.bus.subscribe(keys.done(run), Done, self._on_done)
        self.bus.serve(keys.log(run, self.robot), core.snapshot)
        # gap repair (docs/PROTOCOL.md §5): our last Commands and Reports by k; see _chase
        self.fetcher = Fetcher(self.bus, RoundTrip(), timeout=float(sc.world.step_timeout))
        self.cmd_out = Sender(keys.cmd(run, self.robot), on_held=self._chase)
        self.report_out = Sender(keys.report(run, self.robot), on_held=self._chase)
        cmd_out, report_out = self.cmd_out, self.report_out
        self._repair_q = [serve(self.bus, cmd_out.key, lambda _key: cmd_out),
                          serve(self.bus, report_out.key, lambda _key: report_out)]

    # ------------------------------------------------------------------ handlers (zenoh's threads)

    def _on_obs(self, key: str, msg: Observation) -> None:
        if msg.robot == self.robot:
            trace.event("obs", msg.k)
            self.inputs.observed(msg.k)
            self.inbox.push(msg)

    def _act_here(self, msg: Observation) -> None:
        """Act on ``msg`` on the Zenoh thread that completed its inputs (the Sequencer decided)."""
        self.inputs.plans.release(msg.k - 1)  # as the loop's wait for it would
        self.act(msg)

    def _chase(self, k: int) -> None:
        """(Zenoh's thread.) Asked for our k before we sent it: fetch what we miss from its own sender."""
        if not self.args.lockstep or self.stopping:
            return
        what = self.inputs.to_fetch(k, self.inbox.newest)
        if what == "obs":
            self.fetcher.fetch(keys.obs(self.run_id, self.robot), k, Observation.decode, self._on_obs)
        elif what == "plan":
            self.fetcher.fetch(keys.plan(self.run_id), k - 1, Plan.decode, self._on_plan)

    def _on_plan(self, key: str, msg: Plan) -> None:
        trace.event("plan", msg.k)
        self.inputs.on_plan(msg)
        self.inbox.kick()

    def _query_map(self, timeout: float, level: int) -> None:
        """Ask the latched map (and coverage grid, by frontier) before the first plan and when behind."""
        asks: list[tuple[str, type[KnownMapMsg] | type[Coverage]]] = [(keys.known_map(self.run_id), KnownMapMsg)]
        if self.core is not None and self.core.by_frontier:
            asks.append((keys.coverage(self.run_id), Coverage))
        for key, cls in asks:
            try:
                for m in self.bus.query(key, cls, timeout=timeout):
                    self.inputs.on_latched(m)
            except Exception as exc:
                self.log.log(level, "%s query: %s", key, exc)

    def _on_done(self, key: str, msg: Done) -> None:
        self._done = True

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "coordinator" and alive:
            first = self.inputs.coordinator_appeared(peer.incarnation)
            if first is not None and self.core is not None:  # (None before setup, which then looks)
                self.core.coordinator_appeared(first)
        self.inputs.plans.poke()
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
                if self.args.lockstep and not self._await_plan(obs.k):
                    self.log.warning("no plan %d within %.1f s: acting on the last one", obs.k - 1,
                                     self.inputs.plans.timeout)
                wanted = self.inputs.missing_map()  # (a plan lost for good: never in a run without faults)
                if wanted is not None:
                    self.stats.map_asks += 1
                    self.log.warning("tick %d: the plan names map %d, never received: asking for it", obs.k, wanted)
                    self._query_map(self.inputs.plans.timeout, logging.WARNING)
                self.act(obs, skipped)
            finally:
                self.inbox.done()

    def _await_plan(self, k: int) -> bool:
        """Wait for Plan k−1 if Observation k waits for it; False if it did not come. A coordinator
        whose token vanished while we waited is waited for through an outage (:meth:`through_outage`):
        once, so a coordinator really gone costs one tick up to ``RESUME_WAIT``, not every tick."""
        owed = self.inputs.in_step(k)
        came = self.inputs.wait(k)
        if not owed or self.inputs.plans.complete(k - 1) or self.inputs.coordinator_owed():
            return came
        if self.through_outage(lambda peers: any(p.role == "coordinator" for p in peers)):
            return self.inputs.wait(k)
        return came

    # ------------------------------------------------------------------ one tick

    def act(self, obs: Observation, skipped: Sequence[Observation] = ()) -> None:
        """One tick on ``obs``; ``skipped``: older observations not acted on (realtime)."""
        core = self.core
        assert core is not None
        t0 = time.perf_counter()
        trace.event("act", obs.k)
        got = self.inputs.take()
        # the command, then the report: the world's barrier waits for the command, while the report is
        # needed only for the next plan; a put wakes the router and the receiver, which can preempt us
        cmd = core.act(obs, got.plan, got.maps, got.coverage, self._done, skipped).encode()
        self.cmd_pub.put(cmd)
        self.cmd_out.sent(obs.k, cmd)
        trace.event("cmd", obs.k)
        report = core.report().encode()
        self.report_pub.put(report)
        self.report_out.sent(obs.k, report)
        trace.event("report", obs.k)
        if self.rec and self.viz is not None:  # record: after the command and the report are out
            t1 = time.perf_counter()
            core.record(self.viz)
            self.stats.t_viz += time.perf_counter() - t1
        self.stats.t_act += time.perf_counter() - t0
        if (dec := core.last_decision) is not None and dec.events:
            self.log.debug("k=%d %s: %s (%.1f ms)", obs.k, dec.mode, "; ".join(dec.events),
                           1e3 * (time.perf_counter() - t0))

    def teardown(self) -> None:
        self.inbox.idle(5.0)  # a tick being acted on by a Zenoh thread ends first (the stop is set)
        if self.viz is not None:
            self.viz.flush()
        core = self.core
        if core is not None:
            if core.ticks:
                self.log.info("%s", self.stats.line(core.ticks, core.state.tree.updates, self.inputs.plans.timeouts))
            try:
                core.mlog.sync()
            finally:
                core.mlog.close()
        self.inputs.plans.close()
        for out in filter(None, (getattr(self, "cmd_out", None), getattr(self, "report_out", None))):
            out.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hysense node agent", description="hysense agent: one robot's planner")
    parser.add_argument("--id", dest="node_id", required=True, help="robot id (0 … N−1)")
    try:
        args = NodeArgs.from_namespace(add_node_args(parser).parse_args(argv))
    except ValueError as exc:
        parser.error(str(exc))
    return profiled(AgentNode(args))

"""The coordinator process: the bus wired to :class:`coordinator.core.Coordinator` (DESIGN §3, §4, §7).

Inputs (Zenoh threads only enqueue; the node's loop does the work):

- ``robot/*/report`` → a queue of every report (so none is lost, late or not) and, in lockstep, the
  :class:`runtime.lockstep.Gate` that counts who delivered k;
- ``world/tick`` → the tick to plan for;
- liveliness: agents joining (a first start, or a new incarnation: its log is pulled) and vanishing
  (its assignments go to the others at the next plan).

Each step, for the newest tick k:

1. lockstep: wait for ``Report k`` of every live agent, up to world.step_timeout (then go on without
   the missing ones, with a warning); realtime: no wait;
2. merge liveliness changes and every queued report; pull the log of an agent whose k jumped (a lost
   report) or that just joined;
3. publish ``Plan k`` (every tick; its version bumps on change), ``KnownMap`` on ``coord/map`` when it
   changed, ``Done`` on ``coord/done`` (three times, then kept available by query), and log to Rerun.

``Status`` goes out on ``coord/status`` about twice per second of wall time. At start (so after a
restart too) the node pulls every live agent's measurement log and rebuilds its state from it.
Queryables: ``coord/map`` (latched map), ``coord/plan`` (latest plan), ``coord/done`` (once done) and
``coord/state`` (``CoordState``: fused ids, beliefs, refusion error, for the end-of-run audit).
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from collections.abc import Sequence

from coordinator.core import Coordinator
from coordinator.viz import CoordViz
from runtime import keys
from runtime.bus import Peer, RateLimitedLog
from runtime.lockstep import Gate
from runtime.messages import AgentLog, Report, Tick
from runtime.node import Node, parse_node_args

STATUS_PERIOD = 0.5  # s of wall time between Status messages
DONE_REPEATS = 3  # Done is published on this many steps (and stays available by query)
LOG_TIMEOUT = 2.0  # s to wait for an agent's log


class CoordinatorNode(Node):
    role = "coordinator"

    # ------------------------------------------------------------------ set-up

    def setup(self) -> None:
        if self.scenario is None:
            raise RuntimeError("the coordinator needs --scenario")
        self._run: str = self.args.run
        self.core = Coordinator(self.scenario, self.incarnation)
        self.lockstep = self.args.lockstep
        self.step_timeout = float(self.scenario.world.step_timeout)
        self.gate: Gate[int, bool] = Gate()
        self.reports: queue.SimpleQueue[Report] = queue.SimpleQueue()
        self.peers: queue.SimpleQueue[tuple[Peer, bool]] = queue.SimpleQueue()
        self._tick_cv = threading.Condition()
        self._tick: Tick | None = None
        self._lock = threading.Lock()  # guards self.core between the loop and the state queryable
        self._plan_bytes: bytes | None = None
        self._map_bytes: bytes = self.core.known_map().encode()
        self._done_bytes: bytes | None = None
        self._ratelog = RateLimitedLog(self.log, period=5.0)
        self.viz = CoordViz(self.rec, self.core)
        run = self._run
        self.bus.subscribe(keys.report(run, "*"), Report, self._on_report)
        self.bus.subscribe(keys.tick(run), Tick, self._on_tick)
        self.bus.serve(keys.known_map(run), lambda _p: self._map_bytes)
        self.bus.serve(keys.plan(run), lambda _p: self._plan_bytes)
        self.bus.serve(keys.done(run), lambda _p: self._done_bytes)
        self.bus.serve(keys.coord_state(run), self._serve_state)
        self.pub_plan = self.bus.publisher(keys.plan(run))
        self.pub_map = self.bus.publisher(keys.known_map(run))
        self.pub_done = self.bus.publisher(keys.done(run))
        self.pub_status = self.bus.publisher(keys.status(run), block=False)

    # ------------------------------------------------------------------ handlers (Zenoh threads)

    def _on_report(self, key: str, rep: Report) -> None:
        if keys.robot_of(self._run, key) != rep.robot:
            self._ratelog(30, "report-key", "report for robot %d on key %s ignored", rep.robot, key)
            return
        self.reports.put(rep)
        if self.lockstep:
            self.gate.offer(rep.k, rep.robot, True)

    def _on_tick(self, key: str, tick: Tick) -> None:
        with self._tick_cv:
            if self._tick is None or tick.k > self._tick.k:
                self._tick = tick
                self._tick_cv.notify_all()

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "agent":
            self.peers.put((peer, alive))
            self.gate.poke()

    def _serve_state(self, _payload: bytes | None) -> bytes:
        with self._lock:
            return self.core.state(max(self.core.k, 0)).encode()

    # ------------------------------------------------------------------ helpers

    def live_agents(self) -> set[int]:
        out = set()
        for p in self.bus.live("agent"):
            try:
                out.add(int(p.id))
            except ValueError:
                continue
        return out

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
        if not logs:
            self.log.warning("log of robot %d: no reply within %.1f s", robot, LOG_TIMEOUT)
        return n

    def _absorb_inputs(self) -> None:
        """Liveliness changes, then every queued report; logs pulled for joins and gaps."""
        pulls: set[int] = set()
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
                    if known is None or peer.incarnation > known.incarnation or not known.live:
                        pulls.add(rid)
                    self.core.on_robot_joined(rid, peer.incarnation)
                else:
                    newest = self.bus.newest("agent", rid)
                    if newest is None:
                        self.core.on_robot_lost(rid, peer.incarnation)
        while True:
            try:
                rep = self.reports.get_nowait()
            except queue.Empty:
                break
            with self._lock:
                if self.core.on_report(rep):
                    pulls.add(rep.robot)
        for rid in sorted(pulls):
            self.pull_log(rid, recovery=False)

    def _wait_tick(self, after: int) -> Tick | None:
        """The newest tick with k > ``after``, or None after a short wait (to keep Status going)."""
        with self._tick_cv:
            if self._tick is None or self._tick.k <= after:
                self._tick_cv.wait(0.1)
            t = self._tick
        return t if t is not None and t.k > after else None

    # ------------------------------------------------------------------ the loop

    def recover(self) -> None:
        """Pull every live agent's log and rebuild (a first start finds them empty or absent)."""
        agents = sorted(self.live_agents())
        total = 0
        for rid in agents:
            total += self.pull_log(rid, recovery=True)
        with self._lock:
            for rid in agents:
                p = self.bus.newest("agent", rid)
                if p is not None:
                    self.core.on_robot_joined(rid, p.incarnation)
            self._map_bytes = self.core.known_map().encode()
        self.log.info("recovery: %d measurement(s) from %d agent log(s)", total, len(agents))

    def loop(self) -> None:
        self.recover()
        self.pub_map.put(self._map_bytes)
        last_k = -1
        map_version = self.core.reg.map_version
        last_status = 0.0
        done_sent = 0
        while not self.stopping:
            tick = self._wait_tick(last_k)
            now = time.monotonic()
            if tick is None:
                self._absorb_inputs()
                if now - last_status >= STATUS_PERIOD:
                    last_status = now
                    with self._lock:
                        self.pub_status.put(self.core.status(max(self.core.k, 0)))
                continue
            k = tick.k
            if self.lockstep:
                got, missing = self.gate.wait(k, self.live_agents, self.step_timeout, stop=self.stop_event)
                if missing and not self.stopping:
                    self._ratelog(30, "missing", "tick %d: no report from robot(s) %s within %.1f s; "
                                  "going on without", k, sorted(missing), self.step_timeout)
            self._absorb_inputs()
            with self._lock:
                plan = self.core.make_plan(k)
                done = self.core.done(k)
                events = self.core.drain_events()
                new_map = self.core.reg.map_version != map_version
                if new_map:
                    map_version = self.core.reg.map_version
                    self._map_bytes = self.core.known_map().encode()
                status = self.core.status(k) if now - last_status >= STATUS_PERIOD else None
            self._plan_bytes = plan.encode()
            self.pub_plan.put(self._plan_bytes)
            if new_map:
                self.pub_map.put(self._map_bytes)
            if done is not None and done_sent < DONE_REPEATS:
                self._done_bytes = done.encode()
                self.pub_done.put(self._done_bytes)
                done_sent += 1
            if status is not None:
                last_status = now
                self.pub_status.put(status)
            for e in events:
                level = {"warn": 30, "debug": 10}.get(e.level, 20)
                self.log.log(level, "k=%d %s", e.k, e.text)
            self.viz.log_tick(k, plan, events)
            last_k = k

    def teardown(self) -> None:
        core = getattr(self, "core", None)
        if core is None:
            return
        self.gate.close()
        self.viz.flush()
        with self._lock:
            st = core.status(max(core.k, 0))
            err = core.reg.refusion_error()
        try:
            self.pub_status.put(st)
        except Exception as exc:
            self.log.debug("final status: %s", exc)
        self.log.info("final: k=%d, %d/%d classified, %d fused (%d recovered, %d repaired), refusion error %.2g",
                      core.k, st.classified, st.goal, len(core.reg.measurements), core.recovered_from,
                      core.repaired, err)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_node_args(argv, prog="python -m coordinator",
                           description="The hysense coordinator: fusion, information value, assignment.")
    return CoordinatorNode(args, argparse.Namespace()).run()

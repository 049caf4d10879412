"""The world process: the clock master of the run, a thin shell around ``WorldSim``.

Start-up: before tick 0 the world waits until the coordinator and all robots.count agents have
liveliness tokens, or until world.startup_timeout of wall time passes with no process appearing that
had not been seen (each newcomer restarts the clock, so the budget grows with the fleet).

Lockstep (default): for k = 0, 1, …: publish each live robot's ``Observation k``, then ``Tick k``
(robots_live); wait for ``Command k`` of every agent that got Observation k and is still live
(agents wait for Plan k−1 themselves, so the world does not wait for plans); step the physics by
dt; k+1. A barrier that waits longer than world.step_timeout holds the missing robots' last
commands (zero-order hold) and logs a warning. A robot's measurements go out again in its next
observations until a Command computed on them comes (the agent logs an observation's measurements
before it commands): those of an agent killed before it logged them reach its next incarnation.

Realtime (``--realtime X``): tick k at X × wall clock (runtime.lockstep.Pacer), never wait; each robot
drives with the latest command that arrived.

The protocol's parts are runtime/lockstep.py's: the agents' liveliness and incarnations
(:class:`~runtime.lockstep.Peers`), and one declared join of the agents' commands
(:class:`~runtime.join.Join`): exact in lockstep (Command k of every robot owed one, with its gap
repair), latest in realtime; either way the robot's newest command is what it drives with. This
shell hands those to ``WorldSim.step`` and publishes what ``WorldSim.sense`` returns.

Either way, a command watchdog (``watchdog`` in world/sim.py) stops a robot whose newest command is
more than world.command_timeout of sim time old (counted in ``Truth.watchdog_stops``); a robot whose
agent is gone (its newest liveliness token vanished) gets v = w = 0 and stays in the world as an
obstacle; commands from an older incarnation than the newest token seen for that robot are ignored
and counted (``Truth.ignored_commands``). Ticking stops when ``Done`` arrives on coord/done, or when
sim time passes world.time_limit + TIME_MARGIN; the process then keeps serving ``world/truth``
(answered at any time) until it is shut down. Once Done(k) arrived the truth is reported as it stood
at tick k (the world may have stepped past k meanwhile, by an amount that depends on timing), so a
lockstep run's truth and trajectory hash are repeatable.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Sequence

import numpy as np

from hysense.runtime import keys, trace
from hysense.runtime.bus import Peer, RateLimitedLog
from hysense.runtime.gaps import GapRepair, RoundTrip
from hysense.runtime.join import Join
from hysense.runtime.lockstep import Pacer, Peers
from hysense.runtime.messages import Command, Done, Tick, Truth
from hysense.runtime.node import Node, NodeArgs
from hysense.runtime.records import Level
from hysense.runtime.repair import Fetcher, Sender, serve
from hysense.runtime.scenario import Scenario
from hysense.world.sim import WorldSim, watchdog
from hysense.world.viz import WorldViz

TIME_MARGIN = 5.0  # s of sim time past world.time_limit before the world stops ticking on its own


class WorldNode(Node):
    role = "world"
    needs_truth = True

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        # state touched by Zenoh handlers, which may run before setup()
        self.n = 0
        self.sim_lock = threading.Lock()
        self.agents: Peers[int] = Peers()
        # the agents' commands: Command k of every robot observed at k and live (lockstep), or the
        # newest of each (realtime); its timeout and repair are set in setup
        self.cmds: Join[int, Command] = Join(self.live_robots, 0.0, stop=self.stop_event,
                                             policy="exact" if self.args.lockstep else "latest")
        self._state_lock = threading.Lock()  # cmds' offers, ignored_commands, events; taken before the Peers' lock
        self.ignored_commands = 0
        self.done: Done | None = None
        self.warn = RateLimitedLog(self.log, period=5.0)
        self.held_ticks = 0
        self.watchdog_stops = 0
        self.viz_time = 0.0  # s of wall time spent logging to Rerun while ticking
        self.events: list[tuple[Level, str]] = []  # (level, text) from handlers, logged by the loop

    def setup(self) -> None:
        if self.scenario is None:
            raise ValueError("the world needs --scenario")
        sc = self.scenario
        run = self.run_id
        self.sim = self.make_sim(sc)
        self.sim.geom.warm_up()  # before we are live: a first compile takes seconds (world/kernels.py)
        self.n = len(sc.starts)
        self.tick_pub = self.bus.publisher(keys.tick(run))
        self.obs_pubs = [self.bus.publisher(keys.obs(run, i)) for i in range(self.n)]
        self.viz = WorldViz(self.rec, sc)
        self.viz.static()
        self.viz.truth_static(self.sim.model.conditions)
        self.bus.subscribe(keys.cmd(run, "*"), Command, self._on_cmd)
        self.bus.subscribe(keys.done(run), Done, self._on_done)
        self.bus.serve(keys.truth(run), self._serve_truth)
        # gap repair (runtime/gaps.py): a missing Command k is asked of its agent once the others are
        # in; each robot's latest observations are served by k (an agent asks for a lost one)
        self.timer = RoundTrip()
        self.fetcher = Fetcher(self.bus, self.timer, timeout=sc.world.step_timeout)
        # (the request carries nothing: an agent that lost Observation k fetches it from obs_out)
        self.cmds.repair = GapRepair(self.timer, lambda r, k: self.fetcher.fetch(
            keys.cmd(run, r), k, Command.decode, self._on_cmd))
        self.cmds.timeout = sc.world.step_timeout
        self.obs_out = [Sender(keys.obs(run, i), keep=4) for i in range(self.n)]
        self._obs_q = serve(self.bus, keys.obs(run, "*"), self._obs_sender)

    def make_sim(self, sc: Scenario) -> WorldSim:
        """The pure core this shell wires to the bus (bench/bench_floor.py gives it a null one)."""
        return WorldSim(sc, redeliver=True)  # (a measurement unacknowledged goes out again)

    # ------------------------------------------------------------------ handlers (zenoh threads)
    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "agent":
            try:
                r = int(peer.id)
            except ValueError:
                return
            with self._state_lock:
                if r >= 0 and self.agents.update(r, peer.incarnation, alive):
                    self.cmds.forget(r)  # a new incarnation starts from its own commands
                self.events.append(("INFO" if alive else "WARN",
                                    f"agent {peer.id} incarnation {peer.incarnation} {'joined' if alive else 'lost'}"))
        self.cmds.poke()

    def _on_cmd(self, key: str, msg: Command) -> None:
        r = keys.robot_of(self.run_id, key)
        if r is None or r != msg.robot or not 0 <= r < self.n:
            return
        with self._state_lock:
            if not self.agents.current(r, msg.incarnation):
                self.ignored_commands += 1
                return
            if trace.ENABLED:  # (no string built per command otherwise)
                trace.event(f"cmd/{r}", msg.k)
            self.cmds.offer(msg.k, r, msg)
        # the agent logged the measurements of Observation k, and of every observation it skipped
        # (realtime), before commanding; each observation up to k carried those not acknowledged yet
        self.sim.ack(r, msg.k)

    def _obs_sender(self, key: str) -> Sender | None:
        r = keys.robot_of(self.run_id, key)
        return self.obs_out[r] if r is not None and 0 <= r < self.n else None

    def _on_done(self, key: str, msg: Done) -> None:
        if self.done is None:
            self.done = msg
            self.log.info("done at k=%d (%s, %d classified)", msg.k, msg.reason, msg.classified)
            self.cmds.close()

    def _serve_truth(self) -> Truth:
        with self.sim_lock:
            return self._truth()

    def _truth(self) -> Truth:
        """Now, or once Done arrived as things stood at the Done's tick (repeatable; see WorldSim.truth)."""
        with self._state_lock:
            ignored = self.ignored_commands
        done = self.done
        return self.sim.truth(ignored_commands=ignored, at=done.k if done is not None else None,
                              watchdog_stops=self.watchdog_stops, held_ticks=self.held_ticks)

    # ------------------------------------------------------------------ liveness
    def live_robots(self) -> list[int]:
        """Robots whose newest agent incarnation holds a liveliness token."""
        return sorted(r for r in self.agents.live() if r < self.n)

    def _everyone_here(self, peers: Sequence[Peer]) -> bool:
        agents = {p.id for p in peers if p.role == "agent"}
        coord = any(p.role == "coordinator" for p in peers)
        return coord and all(str(i) in agents for i in range(self.n))

    def _wait_everyone(self, quiet: float) -> bool:
        """Until everyone is here (True), or ``quiet`` s pass with no process we had not seen (False)."""
        seen: set[Peer] = set()
        while not self.stopping:
            seen |= set(self.bus.live())
            known = frozenset(seen)

            def settled(peers: list[Peer], known: frozenset[Peer] = known) -> bool:
                return self._everyone_here(peers) or not known.issuperset(peers)

            if self.bus.wait_live(settled, quiet, stop=self.stop_event):
                if self._everyone_here(self.bus.live()):
                    return True
                continue  # a newcomer: the quiet period starts again
            return False
        return False

    # ------------------------------------------------------------------ the clock
    def loop(self) -> None:
        sc = self.scenario
        assert sc is not None  # setup() refuses to start without one
        t0 = time.monotonic()
        if not self._wait_everyone(sc.world.startup_timeout):
            if self.stopping:
                return
            peers = self.bus.live()
            self.log.warning("start-up: after %.0f s only %s are live; starting anyway",
                             time.monotonic() - t0, sorted(f"{p.role}/{p.id}" for p in peers))
        self.log.info("tick 0 (%d agents live)", len(self.live_robots()))
        wall0 = time.monotonic()
        pacer = None if self.args.lockstep else Pacer(self.args.realtime, self.sim.dt, stop=self.stop_event)
        limit = sc.world.time_limit + TIME_MARGIN
        timeout_ticks = max(1, round(sc.world.command_timeout / self.sim.dt))
        while not self.stopping and self.done is None and self.sim.t <= limit:
            k = self.sim.k
            if pacer is not None:
                pacer.wait(k)
                if self.stopping:
                    break
            elif not self.bus.live("agent") and not self.bus.live("coordinator"):
                # lockstep with nobody there (the router is gone, or a link is cut): stepping on alone
                # would race sim time ahead of the fleet; wait for someone to come back
                self.log.warning("tick %d: no agent and no coordinator live: pausing", k)
                while not self.stopping and not self.bus.live("agent") and not self.bus.live("coordinator"):
                    self.stop_event.wait(0.05)
                continue
            live = self.live_robots()
            self._publish(k, live)
            if self.done is not None or (pacer is None and not self._barrier(k, live)):
                break
            self._step(k, timeout_ticks)
        why = "done" if self.done is not None else ("time limit" if self.sim.t > limit else "stopped")
        self.log.info("ticking ended at k=%d, t=%.1f s (%s); %d ticks held; %d watchdog stops; %d command(s) "
                      "asked for (%d answered, round trip %.2f ms); serving truth", self.sim.k, self.sim.t, why,
                      self.held_ticks, self.watchdog_stops, self.fetcher.sent, self.fetcher.replies,
                      1e3 * self.timer.srtt)
        v0 = time.perf_counter()  # record: the end of the run, and the truth as it stands
        self.viz.flush()
        self.viz_time += time.perf_counter() - v0
        if self.rec:
            wall = max(time.monotonic() - wall0, 1e-9)
            self.log.info("recording cost %.2f ms per tick, %.1f%% of the wall time while ticking",
                          1e3 * self.viz_time / max(self.sim.k, 1), 100 * self.viz_time / wall)
        with self.sim_lock:
            self.viz.truth(self._truth())
        self.viz.flush()
        while not self.stop_event.wait(0.5):
            pass

    def _barrier(self, k: int, live: list[int]) -> bool:
        """(Lockstep.) Wait for Command k of the robots observed at k that are still live (one that joins
        mid-tick got no Observation k and starts at k+1; one that dies stops being waited for); the
        missing ones keep their last command. False: stop ticking (stopping, or Done meanwhile)."""
        _, missing = self.cmds.wait(k, at=live)
        trace.event("cmds", k)
        if self.stopping or (self.done is not None and missing):
            return False
        if missing:
            self.held_ticks += 1
            if self.warn(30, "barrier", "tick %d: no command from %s within %.1f s: holding their last",
                         k, sorted(missing), self.cmds.timeout):
                self.viz.event(k, self.sim.t, f"tick {k}: no command from {sorted(missing)}: holding "
                               "their last", "WARN")  # record
        return True

    def _step(self, k: int, timeout_ticks: int) -> None:
        """Step the physics by dt with each robot's newest command (watchdog: stale ones stop; a robot
        that is gone, or whose incarnation sent nothing yet, stops and stays as an obstacle)."""
        sc = self.scenario
        assert sc is not None  # setup() refuses to start without one
        newest = self.cmds.latest()
        cmds, stopped = watchdog(k, {r: (m.k, m.v, m.w) for r, m in newest.items()}, timeout_ticks)
        live_now = set(self.live_robots())
        stopped = [r for r in stopped if r in live_now]  # a robot whose agent is gone stops anyway (below)
        if stopped:
            self.watchdog_stops += len(stopped)
            if self.warn(30, "watchdog", "tick %d: newest commands of %s are over %.2f s old: stopping them",
                         k, stopped, sc.world.command_timeout):
                self.viz.event(k, self.sim.t, f"tick {k}: watchdog stops {stopped} (stale commands)", "WARN")  # record
        for r in range(self.n):
            if r not in live_now or r not in cmds:
                cmds[r] = (0.0, 0.0)
        trace.event("step", k)
        with self.sim_lock:
            self.sim.step(cmds)
            contacts = self.sim.physics.take_contacts()
        for r, pair, other, (x, y) in contacts:
            what = f"robot {r} hit {pair.split('-', 1)[1]}" + (f" {other}" if other is not None else "")
            self.log.warning("tick %d: collision: %s at (%.2f, %.2f)", k, what, x, y)
            self.viz.event(k, self.sim.t, f"tick {k}: collision: {what} at ({x:.2f}, {y:.2f})", "WARN")  # record

    def _publish(self, k: int, live: list[int]) -> None:
        trace.event("sense", k)
        with self.sim_lock:
            obs = self.sim.sense(live)
            t = self.sim.t
            poses = self.sim.poses()
            res = self.sim.last
            meas = self.sim.last_measurements
        trace.event("sensed", k)
        # the observations first: the agents are on the tick's critical path, the Tick's readers (the
        # coordinator, the launcher) are not
        for o in obs:
            payload = o.encode()
            self.obs_pubs[o.robot].put(payload)
            self.obs_out[o.robot].sent(k, payload)
        self.tick_pub.put(Tick(k=k, t=t, robots_live=live, mode="lockstep" if self.args.lockstep else "realtime"))
        trace.event("published", k)
        if self.rec:  # record: after publishing, so that it overlaps with the agents' work on tick k
            v0 = time.perf_counter()
            with self._state_lock:
                events, self.events = self.events, []
            for level, text in events:
                self.viz.event(k, t, text, level)
            self.viz.tick(k, t, poses, res.ranges if res else None, np.asarray(live, dtype=np.int64),
                          self.sim.geom.angles, meas)
            self.viz_time += time.perf_counter() - v0

    def teardown(self) -> None:
        self.cmds.close()
        for out in getattr(self, "obs_out", ()):
            out.close()
        viz = getattr(self, "viz", None)
        if viz is not None:
            viz.flush()


def main(argv: Sequence[str] | None = None) -> int:
    return WorldNode.main(argv)

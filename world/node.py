"""The world process, the clock master: ``WorldSim`` wired to the bus (docs/INTERNALS.md, "Lockstep").
After :func:`world.fleet.wait_everyone`, for k = 0, 1, …: ``Observation k`` of each live robot, then
``Tick k``; lockstep: wait for ``Command k`` of every robot observed at k and still live (the
:class:`world.fleet.Fleet`), realtime: tick on a ``Pacer``; step. Ticking stops at ``Done`` or past
``WorldSim.t_end``; ``world/truth`` is served until shutdown."""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Iterable, Sequence

from hysense.runtime import keys, trace
from hysense.runtime.bus import Peer, RateLimitedLog
from hysense.runtime.gaps import GapRepair, RoundTrip
from hysense.runtime.lockstep import Pacer
from hysense.runtime.messages import Command, Done, Tick, Truth
from hysense.runtime.node import Node, NodeArgs
from hysense.runtime.repair import Fetcher, Sender, serve
from hysense.runtime.scenario import Scenario
from hysense.world.fleet import Fleet, all_of, someone_live, wait_everyone
from hysense.world.sim import WorldSim
from hysense.world.viz import WorldViz


class WorldNode(Node):
    role = "world"
    needs_truth = True

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        super().__init__(args, extra)
        self.sim_lock = threading.Lock()
        self.fleet = Fleet(0, self.args.lockstep, stop=self.stop_event)  # (handlers may run before setup)
        self.done: Done | None = None
        self.warn = RateLimitedLog(self.log, period=5.0)
        self.viz_time = 0.0  # s of wall time spent logging to Rerun while ticking

    def setup(self) -> None:
        if self.scenario is None:
            raise ValueError("the world needs --scenario")
        sc = self.scenario
        run = self.run_id
        self.sim = self.make_sim(sc)
        self.sim.geom.warm_up()  # before we are live: a first compile takes seconds (world/kernels.py)
        n = self.fleet.n = len(sc.starts)
        self.tick_pub = self.bus.publisher(keys.tick(run))
        self.obs_pubs = [self.bus.publisher(keys.obs(run, i)) for i in range(n)]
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
        self.fleet.cmds.repair = GapRepair(self.timer, lambda r, k: self.fetcher.fetch(
            keys.cmd(run, r), k, Command.decode, self._on_cmd))
        self.fleet.cmds.timeout = sc.world.step_timeout
        self.obs_out = [Sender(keys.obs(run, i), keep=4) for i in range(n)]
        self._obs_q = serve(self.bus, keys.obs(run, "*"), self._obs_sender)

    def make_sim(self, sc: Scenario) -> WorldSim:  # the pure core (bench/floor_cores.py gives a null one)
        return WorldSim(sc, redeliver=True)  # (a measurement unacknowledged goes out again)

    # ------------------------------------------------------------------ handlers (zenoh threads)
    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role == "agent":
            self.fleet.on_token(peer.id, peer.incarnation, alive)
        self.fleet.cmds.poke()

    def _on_cmd(self, key: str, msg: Command) -> None:
        r = keys.robot_of(self.run_id, key)
        if self.fleet.on_command(r, msg):
            if trace.ENABLED:  # (no string built per command otherwise)
                trace.event(f"cmd/{msg.robot}", msg.k)
            # its agent logged the measurements of every observation up to k before commanding
            self.sim.ack(msg.robot, msg.k)

    def _obs_sender(self, key: str) -> Sender | None:
        r = keys.robot_of(self.run_id, key)
        return self.obs_out[r] if r is not None and 0 <= r < self.fleet.n else None

    def _on_done(self, key: str, msg: Done) -> None:
        if self.done is None:
            self.done = msg
            self.log.info("done at k=%d (%s, %d classified)", msg.k, msg.reason, msg.classified)
            self.fleet.cmds.close()

    def _serve_truth(self) -> Truth:
        """Now, or once Done arrived as things stood at the Done's tick (repeatable; see WorldSim.truth)."""
        with self.sim_lock:
            done = self.done
            live = set(self.fleet.live())
            return self.sim.truth(at=done.k if done is not None else None,
                                  gone=[r for r in range(self.sim.n) if r not in live], **self.fleet.counts())

    # ------------------------------------------------------------------ the clock
    def loop(self) -> None:
        sc = self.scenario
        assert sc is not None  # setup() refuses to start without one
        t0 = time.monotonic()
        if not wait_everyone(self.bus, self.fleet.n, sc.world.startup_timeout, self.stop_event):
            if self.stopping:
                return
            self.log.warning("start-up: after %.0f s only %s are live; starting anyway", time.monotonic() - t0,
                             sorted(f"{p.role}/{p.id}" for p in self.bus.live()))
        self.log.info("tick 0 (%d agents live)", len(self.fleet.live()))
        wall0 = time.monotonic()
        pacer = None if self.args.lockstep else Pacer(self.args.realtime, self.sim.dt, stop=self.stop_event)
        live = self.fleet.live()
        while not self.stopping and self.done is None and self.sim.t <= self.sim.t_end:
            k = self.sim.k
            if pacer is not None:
                pacer.wait(k)
                if self.stopping:
                    break
            elif not someone_live(self.bus.live()):  # (lockstep: wait for someone to come back)
                self._pause(k, live)
                continue
            live = self.fleet.live()
            self._publish(k, live)
            if self.done is not None or (pacer is None and not self._barrier(k, live)):
                break
            self._step(k)
        why = "done" if self.done is not None else ("time limit" if self.sim.t > self.sim.t_end else "stopped")
        self.log.info("ticking ended at k=%d, t=%.1f s (%s); %s; %d command(s) asked for (%d answered, round "
                      "trip %.2f ms); serving truth", self.sim.k, self.sim.t, why, self.fleet.summary(),
                      self.fetcher.sent, self.fetcher.replies, 1e3 * self.timer.srtt)
        v0 = time.perf_counter()  # record: the end of the run, and the truth as it stands
        self.viz.flush()
        self.viz_time += time.perf_counter() - v0
        if self.rec:
            self.log.info("recording cost %.2f ms per tick, %.1f%% of the wall time while ticking",
                          1e3 * self.viz_time / max(self.sim.k, 1),
                          100 * self.viz_time / max(time.monotonic() - wall0, 1e-9))
        self.viz.truth(self._serve_truth())  # (flushed first)
        super().loop()  # serving the truth until shutdown

    def _barrier(self, k: int, live: list[int]) -> bool:
        """(Lockstep.) Wait for Command k of the robots observed at k still live (the missing ones hold
        their last; while nobody is live the tick waits for them instead, :meth:`_pause`); False: stop
        ticking (stopping, or Done meanwhile)."""
        while True:
            got, missing = self.fleet.cmds.wait(k, at=live)
            trace.event("cmds", k)
            if self.stopping or (self.done is not None and missing):
                return False
            if missing or got.keys() >= set(live) or someone_live(self.bus.live()):
                break
            self._pause(k, live)  # every token vanished while we waited: no death, an outage
        if missing:
            self.fleet.held()
            if self.warn(30, "barrier", "tick %d: no command from %s within %.1f s: holding their last",
                         k, sorted(missing), self.fleet.cmds.timeout):
                self.viz.event(k, self.sim.t, f"tick {k}: no command from {sorted(missing)}: holding "
                               "their last", "WARN")  # record
        return True

    def _pause(self, k: int, before: Iterable[int]) -> None:
        """(Lockstep.) No agent and no coordinator is live: the router is gone or our link is cut (each
        process then sees every token vanish, its own too), not the whole fleet dead, so tick k is not
        stepped without them. Wait for someone to come back, then (:meth:`through_outage`) for the
        coordinator and the agents of ``before`` (each token comes back as its process reconnects),
        so that tick k is decided by the fleet as it was, not by whoever reconnected first."""
        self.log.warning("tick %d: no agent and no coordinator live: pausing", k)
        while not self.stopping and not someone_live(self.bus.live()):
            self.stop_event.wait(0.05)
        robots = list(before)
        self.through_outage(lambda peers: all_of(peers, robots))

    def _step(self, k: int) -> None:
        """Step the physics by dt with what each robot is to apply (:meth:`Fleet.applied`)."""
        cmds, stopped = self.fleet.applied(k, self.sim.timeout_ticks)
        if stopped and self.warn(30, "watchdog", "tick %d: newest commands of %s are over %.2f s old: stopping "
                                 "them", k, stopped, self.sim.scenario.world.command_timeout):
            self.viz.event(k, self.sim.t, f"tick {k}: watchdog stops {stopped} (stale commands)", "WARN")  # record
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
            obs, t = self.sim.sense(live), self.sim.t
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
            self.viz.sensed(k, self.sim, live, self.fleet.take_events())
            self.viz_time += time.perf_counter() - v0

    def teardown(self) -> None:
        self.fleet.cmds.close()
        for out in getattr(self, "obs_out", ()):
            out.close()
        if (viz := getattr(self, "viz", None)) is not None:
            viz.flush()


def main(argv: Sequence[str] | None = None) -> int:
    return WorldNode.main(argv)

"""``hysense node ros2`` (``python -m hysense.bridge``): a run, republished for ROS 2 on the rmw_zenoh wire.

A Zenoh client of the run's router, like every process of the run, with one ROS 2 node
(``hysense_bridge`` unless ``--node-name`` says otherwise) in domain ``--ros-domain`` (default 0).
It subscribes to ``robot/*/obs``, ``robot/*/report``, ``coord/plan``, ``coord/map``, ``coord/coverage``
and ``coord/done`` and to the run's liveliness tokens, and republishes them as the topics of
bridge/convert.py, in the layout of bridge/wire.py. It changes nothing in the run: it holds no
hysense token (unless it is an agent, below), it puts nothing on ``hs/`` keys, and the lockstep barriers
do not know it.

What it costs the run is bounded by ``--rate`` (Hz of wall time, default :data:`RATE`): the hysense
samples wait in Zenoh ring channels (bounded, the oldest dropped; no Python call on Zenoh's threads per
sample) and one worker thread wakes ``rate`` times a second. Each time it publishes the newest state
of the per-tick group: one ``/clock``, one ``/tf`` with every robot, and each robot's newest
``odom`` and ``scan`` (``--rate 0``: every tick instead, each tick's ``/tf`` one message for all
robots, polled every 5 ms). Reports are read the same way: at a rate each robot's newest (its goal and
mode as of that moment: a mode held for less than one period may not show), every one with ``--rate
0`` (each mode change one event). Goals, markers, ``/map`` and ``/hysense/coverage`` are published when
they change (the grids at most once a
second of wall time), and those four are TRANSIENT_LOCAL (bridge/publish.py): a subscriber that joins
late with that durability gets the newest at once; the markers also go again every 5 s of wall time
for volatile subscribers. Events (``/hysense/events`` and ``/rosout``) are published once each, as
they come: processes lost and back, mode changes, the first Done (the coordinator repeats Done).
Topics are declared when they first have data (a robot's goal only once it has one). Every ROS
publisher has congestion control DROP: a slow ROS consumer never backs up into the run. The worker's
counts (published, dropped) are in the log at exit.

``--agent I``: the bridge is also robot I's agent (bridge/agent.py): the launcher starts no hysense
agent for that robot (``hysense run --agent ros2:I``), and ``/robot{I}/cmd_vel`` drives it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from hysense.bridge import cdr, grid, wire
from hysense.bridge import convert as cv
from hysense.bridge.agent import RosAgent
from hysense.bridge.publish import RosNode
from hysense.runtime import keys
from hysense.runtime.bus import Peer
from hysense.runtime.coverage import decode_rows
from hysense.runtime.messages import Coverage, KnownMap, MessageError, Observation, Plan, Report, decoder_of
from hysense.runtime.messages import Done as DoneMsg
from hysense.runtime.node import Node, NodeArgs, add_node_args, profiled
from hysense.runtime.scenario import Scenario, load_scenario

QUEUE = 512
RATE = 20.0  # Hz of wall time: a viewer (rviz2) moves smoothly at 20 frames a second
POLL = 0.005  # s between polls with --rate 0 (every tick)
GRID_PERIOD = 1.0  # s of wall time at least between two /map (or /hysense/coverage) publications
MARKER_REPEAT = 5.0  # s of wall time between repetitions of the markers, for volatile subscribers
DECODE_OBS = decoder_of(Observation)
DECODERS = {"obs": DECODE_OBS, "report": decoder_of(Report), "plan": decoder_of(Plan),
            "map": decoder_of(KnownMap), "coverage": decoder_of(Coverage), "done": decoder_of(DoneMsg)}
LATCHED = (cv.MAP, cv.COVERAGE, cv.OBSTACLES, cv.TARGETS)


def qos(depth: int) -> wire.Qos:
    """The per-tick and event topics: reliable (Zenoh over TCP), volatile (no cache), keep last
    ``depth`` (the bridge's queue)."""
    return wire.Qos(reliability=wire.RELIABLE, durability=wire.VOLATILE, history=wire.KEEP_LAST, depth=depth)


LATCHED_QOS = wire.Qos(reliability=wire.RELIABLE, durability=wire.TRANSIENT_LOCAL, history=wire.KEEP_LAST, depth=1)
ROSOUT_QOS = wire.Qos(reliability=wire.RELIABLE, durability=wire.TRANSIENT_LOCAL, history=wire.KEEP_LAST, depth=1000)


def warm_up() -> None:
    """Build rosbags' type store (1.5 s of CPU) and its serializers of the types it encodes here (code it
    generates at a type's first use, about 1 s of CPU in all) before the run, not at its first events."""
    for msg, typename in ((cv.event(""), cv.TOPICS[cv.EVENTS]), (cv.log(0.0, cv.INFO, "", ""), cv.TOPICS[cv.ROSOUT]),
                          (cv.goal(0.0, (0.0, 0.0)), cv.TOPICS[cv.GOAL]),
                          (cv.obstacles(0.0, [(0, [(0, 0), (1, 0), (0, 1)])]), cv.TOPICS[cv.OBSTACLES]),
                          (cv.occupancy_grid(0.0, np.zeros((1, 1), np.int8), 1.0), cv.TOPICS[cv.MAP])):
        wire.to_cdr(msg, typename)


class Bridge(Node):
    role = "bridge"

    def __init__(self, args: NodeArgs, extra: argparse.Namespace):
        self.agent_robot: int | None = extra.agent
        if extra.agent is not None:  # the bus and the token are robot I's agent's
            args = dataclasses.replace(args, node_id=str(extra.agent))
        super().__init__(args, extra)
        if extra.agent is not None:
            self.role = "agent"
        self.node_name = str(extra.node_name)
        self.domain = int(extra.ros_domain)
        self.depth = int(extra.queue)
        self.rate = float(extra.rate)
        self._events: collections.deque[tuple[int, str, str]] = collections.deque()  # (level, logger, text)
        self._cv = threading.Condition()
        self.dropped = 0
        self.published = 0
        self.ros: RosNode | None = None
        self.agent: RosAgent | None = None
        self._subs: list[Any] = []
        self._rings: dict[str, list[Any]] = {}
        self._goals: dict[int, tuple[float, float] | None] = {}
        self._modes: dict[int, str] = {}
        self._report_k: dict[int, int] = {}
        self._plan_key: Any = None
        self._map_version = -1
        self._obstacles: list[Any] = []
        self._cov_version = -1
        self._seen: np.ndarray | None = None
        self._seen_cell = 0.0
        self._map_due = self._cov_due = False
        self._grids_at = -1e9
        self._markers: dict[str, Any] = {}  # the newest MarkerArray per topic
        self._markers_at = 0.0
        self._done = False
        self._t = 0.0  # sim time of the newest observation
        self._pending: dict[int, list[Observation]] = collections.defaultdict(list)  # (--rate 0) by tick
        self.all_known = True

    def load_scenario(self) -> Scenario | None:
        """The public view, as the coordinator's; and whether every obstacle is known a priori (Table I's
        column, a condition of the run, not truth): /map's free space is then known everywhere."""
        if self.args.scenario is None:
            return None
        sc = load_scenario(self.args.scenario, self.args.seed, list(self.args.overrides))
        self.all_known = sc.prior.obstacles == "all"
        return sc.public()

    # ------------------------------------------------------------------ set-up

    def setup(self) -> None:
        if self.agent_robot is None:
            self.bus.declare_alive = lambda: ""  # type: ignore[method-assign]  # an observer holds no token
        sc = self.scenario
        self.range_max = float(sc.wide.range) if sc is not None else float("inf")
        self.classes = list(sc.sensor_model.classes) if sc is not None else []
        self.dt = float(sc.world.dt) if sc is not None else 0.0
        self.size = tuple(sc.world.size) if sc is not None else (0.0, 0.0)
        self.robots = int(sc.robots.count) if sc is not None else 1
        warm_up()
        self.ros = RosNode(self.bus.session, self.domain, self.node_name)
        q = qos(self.depth)
        for t in (cv.CLOCK, cv.TF, cv.EVENTS):
            self.ros.publisher(t, cv.TOPICS[t], q)
        self.ros.publisher(cv.ROSOUT, cv.TOPICS[cv.ROSOUT], ROSOUT_QOS)
        for t in LATCHED:
            if t != cv.MAP or sc is not None:
                self.ros.publisher(t, cv.TOPICS[t], LATCHED_QOS)
        run = self.run_id
        # every hysense input in a Zenoh ring channel (bounded, the oldest dropped), drained by the worker. At a
        # rate only the newest observation of each robot, plan, map and grid matters: rings of one, one per
        # robot, so that Zenoh replaces what the worker will not read without handing it to Python
        big = max(self.depth, 8 * self.robots)
        newest = 1 if self.rate > 0 else self.depth
        per_robot = self.rate > 0 and sc is not None
        obs_keys = [keys.obs(run, i) for i in range(self.robots)] if per_robot else [keys.obs(run, "*")]
        rep_keys = [keys.report(run, i) for i in range(self.robots)] if per_robot else [keys.report(run, "*")]
        for kind, key, cap in ([("obs", k, newest) for k in obs_keys] +
                               [("report", k, newest if per_robot else 4 * big) for k in rep_keys] +
                               [("plan", keys.plan(run), newest),
                                ("map", keys.known_map(run), newest), ("coverage", keys.coverage(run), newest),
                                ("done", keys.done(run), 4)]):
            sub = self.bus.session.declare_subscriber(key, zenoh.handlers.RingChannel(cap))
            self._subs.append(sub)
            self._rings.setdefault(kind, []).append(sub)
        if self.agent_robot is not None:
            self.agent = RosAgent(self.bus, run, self.agent_robot, self.incarnation, sc)
            self.ros.subscribe(cv.topic(cv.CMD_VEL, self.agent_robot), cv.INBOUND[cv.CMD_VEL], q, self.agent.on_twist)
            self.agent.start()
        self.log.info("ROS 2 node %s in domain %d (zid %s), %s, following %s", self.node_name, self.domain,
                      self.ros.zid, f"at most {self.rate:g} Hz" if self.rate > 0 else "every tick",
                      wire.RMW_ZENOH_DESIGN)

    @property
    def _ros(self) -> RosNode:
        """The ROS node: made in setup(), before anything publishes."""
        assert self.ros is not None
        return self.ros

    def _pub(self, template: str, robot: int) -> Any:
        """Robot ``robot``'s publisher of ``template``, declared when it first has data."""
        name = cv.topic(template, robot)
        pub = self._ros.publishers.get(name)
        return pub if pub is not None else self._ros.publisher(name, cv.TOPICS[template], qos(self.depth))

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role in ("world", "coordinator", "agent") and not (peer.role == "agent" and self.agent is not None
                                                                  and peer.id == str(self.agent_robot)):
            text = f"{peer.role} {peer.id} (incarnation {peer.incarnation}) {'is live' if alive else 'lost'}"
            with self._cv:
                self._events.append((cv.INFO if alive else cv.WARN, f"hysense.{peer.role}.{peer.id}", text))
                self._cv.notify()

    # ------------------------------------------------------------------ the worker

    def loop(self) -> None:
        run = self.run_id
        # coord/map and coord/coverage are latched: ask once for what was published before our subscriptions
        for kind, key, typ in (("map", keys.known_map(run), KnownMap), ("coverage", keys.coverage(run), Coverage)):
            for m in self.bus.query(key, typ, timeout=2.0):
                self._guard(kind, lambda m=m, kind=kind: self._handle(kind, m))
        period = 1.0 / self.rate if self.rate > 0 else POLL
        next_slot = time.monotonic()
        while not self.stopping:
            with self._cv:
                left = next_slot - time.monotonic()
                if not self._events and left > 0:
                    self._cv.wait(min(left, 0.2))
            self._flush_events()
            now = time.monotonic()
            if now >= next_slot:
                self._slot(now)
                next_slot = max(next_slot + period, now + 0.5 * period)
        # what came before the shutdown still goes out (the Done above all, put just before it)
        self._flush_events()
        self._slot(time.monotonic())

    def _flush_events(self) -> None:
        """Publish the liveliness events queued by :meth:`on_peer`, in order."""
        with self._cv:
            events = list(self._events)
            self._events.clear()
        for level, name, text in events:
            self._event(level, name, text)

    def _guard(self, what: str, fn: Any) -> None:
        try:
            fn()
        except MessageError as exc:
            self.log.debug("skipped %s: %s", what, exc)
        except Exception:
            self.log.exception("bridging %s failed", what)

    def _drain(self, kind: str) -> list[tuple[str, bytes]]:
        out = []
        for ring in self._rings[kind]:
            while (sample := ring.try_recv()) is not None:
                out.append((str(sample.key_expr), sample.payload.to_bytes()))
        return out

    def _slot(self, now: float) -> None:
        """One wake-up of the worker: everything that came since the last, published."""
        obs = self._drain("obs")
        if self.rate > 0:  # the newest observation of each robot
            obs = list({key: (key, p) for key, p in obs}.values())
        decoded = []
        for key, p in obs:
            try:
                decoded.append(DECODE_OBS(p, key))
            except MessageError as exc:
                self.log.debug("skipped %s: %s", key, exc)
        if decoded:
            self._guard("observations", lambda: self._stream(decoded))
        for kind in ("report", "plan", "map", "coverage", "done"):
            items = self._drain(kind)
            if kind in ("plan", "map", "coverage"):
                items = items[-1:]  # the newest is all that matters
            for key, p in items:
                self._guard(key, lambda key=key, p=p, kind=kind: self._handle(kind, DECODERS[kind](p, key)))
        if (self._map_due or self._cov_due) and now - self._grids_at >= GRID_PERIOD:
            self._grids_at = now
            self._guard("grids", self._grids)
        if self._markers and now - self._markers_at >= MARKER_REPEAT:
            self._markers_at = now
            for topic, ma in self._markers.items():
                self._put(topic, ma)

    def _stream(self, obs: list[Observation]) -> None:
        """The per-tick group: per tick published, one /clock and one /tf for every robot, odom and scan.
        At a rate, one of each (every robot's newest pose); every tick (``--rate 0``), a tick waits until
        every robot's observation of it is in or the next tick has begun (the world puts all of tick k's
        observations before any of k + 1's, on one session: they arrive in that order)."""
        if self.rate > 0:
            self._publish_tick(obs)
            return
        for o in obs:
            self._pending[o.k].append(o)
        newest = max(self._pending)
        for k in sorted(self._pending):
            if k < newest or len(self._pending[k]) >= self.robots:
                self._publish_tick(self._pending.pop(k))

    def _publish_tick(self, group: list[Observation]) -> None:
        t = max(o.t for o in group)
        self._t = max(self._t, t)
        self._put_cdr(cv.CLOCK, cdr.clock(t))
        self._put_cdr(cv.TF, cdr.tf_at((o.t, o.robot, o.pose) for o in group))
        for o in group:
            self._pub(cv.ODOM, o.robot).put_cdr(cdr.odom(o.t, o.robot, o.pose, o.vel))
            self.published += 1
            if len(o.scan_ranges):
                self._pub(cv.SCAN, o.robot).put_cdr(cdr.scan(o.t, o.robot, np.asarray(o.scan_angles),
                                                             np.asarray(o.scan_ranges), self.range_max))
                self.published += 1

    def _put(self, topic: str, msg: Any) -> None:
        self._ros.publishers[topic].put(msg)
        self.published += 1

    def _put_cdr(self, topic: str, payload: bytes) -> None:
        self._ros.publishers[topic].put_cdr(payload)
        self.published += 1

    def _event(self, level: int, name: str, text: str) -> None:
        """One event, once: ``/hysense/events`` and ``/rosout``."""
        def put() -> None:
            self._put(cv.EVENTS, cv.event(text))
            self._put(cv.ROSOUT, cv.log(self._t, level, name, text))

        self._guard("event", put)

    def _handle(self, kind: str, msg: Any) -> None:
        if kind == "report":
            self._report(msg)
        elif kind == "plan":
            pk = (msg.version, msg.classified)
            if pk != self._plan_key:
                self._plan_key = pk
                t = msg.k * self.dt if self.dt else self._t  # the plan's tick
                ma = cv.targets(t, [(x.id, x.polygon, x.belief, x.classified) for x in msg.targets], self.classes)
                self._markers[cv.TARGETS] = ma
                self._put(cv.TARGETS, ma)
        elif kind == "map":
            if msg.version > self._map_version:
                self._map_version = msg.version
                self._obstacles = [(o.id, o.polygon) for o in msg.obstacles]
                ma = cv.obstacles(self._t, self._obstacles)
                self._markers[cv.OBSTACLES] = ma
                self._put(cv.OBSTACLES, ma)
                self._map_due = True
                self._grids_at = -1e9  # the map grew: /map now, not a second later
        elif kind == "coverage":
            if msg.version > self._cov_version:
                self._cov_version = msg.version
                self._seen = decode_rows(msg.rows, msg.nx, msg.ny)
                self._seen_cell = float(msg.cell)
                self._cov_due = True
                self._map_due = self._map_due or not self.all_known  # free space is where the team has looked
        elif kind == "done":
            if not self._done:  # the coordinator repeats Done (coordinator/node.py): one event for the run
                self._done = True
                self._event(cv.INFO, "hysense.coordinator", f"done at tick {msg.k} ({msg.t:.1f} s): {msg.reason}, "
                            f"{msg.classified} classified")

    def _grids(self) -> None:
        """/map (when the scenario's workspace is known) and /hysense/coverage (once the coordinator sent it)."""
        if self._map_due and cv.MAP in self._ros.publishers:
            self._map_due = False
            occ = grid.occupancy([p for _, p in self._obstacles], self.size, grid.RESOLUTION, self.all_known,
                                 self._seen, self._seen_cell)
            self._put(cv.MAP, cv.occupancy_grid(self._t, occ, grid.RESOLUTION))
        if self._cov_due and self._seen is not None:
            self._cov_due = False
            self._put(cv.COVERAGE, cv.occupancy_grid(self._t, grid.coverage_grid(self._seen), self._seen_cell))

    def _report(self, r: Report) -> None:
        i = r.robot
        last = self._report_k.get(i)
        if self.rate == 0 and last is not None and r.k > last + 1:  # (at a rate, reports are sampled)
            self.dropped += r.k - last - 1
        self._report_k[i] = max(r.k, last if last is not None else r.k)
        if r.goal is not None and r.goal != self._goals.get(i):
            self._goals[i] = r.goal
            self._pub(cv.GOAL, i).put(cv.goal(self._t, r.goal))
            self.published += 1
        if r.mode != self._modes.get(i):
            self._modes[i] = r.mode
            self._event(cv.INFO, f"hysense.agent.{i}", f"robot {i} mode {r.mode} at tick {r.k}")

    def teardown(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self.ros is not None:
            self.ros.close()
        extra = ""
        if self.agent is not None:
            extra = (f"; agent of robot {self.agent_robot}: {self.agent.commands} commands "
                     f"({self.agent.driven} not zero), {self.agent.twists} twists")
        self.log.info("published %d ROS messages; %d reports missed (a full ring: queue %d)%s", self.published,
                      self.dropped, self.depth, extra)

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        p = argparse.ArgumentParser(prog="hysense node ros2", description=__doc__.split("\n")[0])
        add_node_args(p)
        g = p.add_argument_group("ros2")
        g.add_argument("--ros-domain", type=int, default=0, help="ROS_DOMAIN_ID of the topics (default 0)")
        g.add_argument("--node-name", default="hysense_bridge", help="the ROS node's name")
        g.add_argument("--queue", type=int, default=QUEUE, help="bounded queue of hysense samples (default 512)")
        g.add_argument("--rate", type=float, default=RATE, metavar="HZ",
                       help=f"publications of the per-tick topics a second of wall time (default {RATE:g}; "
                            "0: every tick)")
        g.add_argument("--agent", type=int, default=None, metavar="I",
                       help="also be robot I's agent, driven by /robotI/cmd_vel (no hysense agent for it)")
        ns = p.parse_args(argv)
        if ns.ros_domain < 0 or ns.ros_domain > 232:
            p.error(f"--ros-domain {ns.ros_domain}: expected 0..232")
        if ns.queue < 1:
            p.error("--queue: expected at least 1")
        if not (ns.rate >= 0 and ns.rate <= 1000):
            p.error(f"--rate {ns.rate}: expected 0 (every tick) to 1000 Hz")
        try:
            args = NodeArgs.from_namespace(ns)
        except ValueError as exc:
            p.error(str(exc))
        return profiled(cls(args, ns))


def main(argv: Sequence[str] | None = None) -> int:
    return Bridge.main(argv)

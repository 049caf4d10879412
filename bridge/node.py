"""``hysense node ros2`` (``python -m bridge``): a run, republished for ROS 2 on the rmw_zenoh wire.

A Zenoh client of the run's router, like every process of the run, with one ROS 2 node
(``hysense_bridge`` unless ``--node-name`` says otherwise) in domain ``--ros-domain`` (default 0).
It subscribes to ``world/tick``, ``robot/*/obs``, ``robot/*/report``, ``coord/plan``, ``coord/map`` and
``coord/done`` and to the run's liveliness tokens, and republishes them as the topics of
bridge/convert.py, in the layout of bridge/wire.py. It changes nothing in the run: it holds no
hysense token (unless it is an agent, below), it puts nothing on ``hs/`` keys, and the lockstep barriers
do not know it.

A slow ROS consumer never backs up into the run: the samples wait in bounded queues (``--queue``, 512
samples each; when one is full its oldest is dropped): Zenoh ring channels for observations, reports,
plans, the map and Done, and for the Ticks (whose callback wakes the worker) a queue that counts what
it drops. One worker thread drains them, decodes, converts and publishes, each ROS publisher with
congestion control DROP. The
worker's counts (published, dropped) are in the log at exit. The markers are published when they
change and again every 100 ticks, for a viewer that subscribes late; ``coord/map`` is asked for once
at start (it is latched).

``--agent I``: the bridge is also robot I's agent (bridge/agent.py): the launcher starts no hysense
agent for that robot (``hysense run --agent ros2:I``), and ``/robot{I}/cmd_vel`` drives it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from bridge import cdr, wire
from bridge import convert as cv
from bridge.agent import RosAgent
from bridge.publish import RosNode
from runtime import keys
from runtime.bus import Peer
from runtime.messages import Done as DoneMsg
from runtime.messages import KnownMap, MessageError, Observation, Plan, Report, Tick, decoder_of
from runtime.node import Node, add_node_args, profiled

QUEUE = 512
REPEAT = 100  # ticks between repetitions of the newest markers
DECODERS = {"tick": decoder_of(Tick), "obs": decoder_of(Observation), "report": decoder_of(Report),
            "plan": decoder_of(Plan), "map": decoder_of(KnownMap), "done": decoder_of(DoneMsg)}


def qos(depth: int) -> wire.Qos:
    """What our publishers are: reliable (Zenoh over TCP), volatile (no cache), keep last ``depth``
    (the bridge's queue)."""
    return wire.Qos(reliability=wire.RELIABLE, durability=wire.VOLATILE, history=wire.KEEP_LAST, depth=depth)


class Bridge(Node):
    role = "bridge"

    def __init__(self, args: Any, extra: argparse.Namespace):
        self.agent_robot: int | None = extra.agent
        if extra.agent is not None:  # the bus and the token are robot I's agent's
            args = dataclasses.replace(args, node_id=str(extra.agent))
        super().__init__(args, extra)
        if extra.agent is not None:
            self.role = "agent"
        self.domain = int(extra.ros_domain)
        self.depth = int(extra.queue)
        self._q: collections.deque[tuple[str, str, bytes]] = collections.deque()
        self._cv = threading.Condition()
        self.dropped = 0
        self.published = 0
        self.ros: RosNode | None = None
        self.agent: RosAgent | None = None
        self._subs: list[Any] = []
        self._rings: list[tuple[str, Any]] = []
        self._goals: dict[int, tuple[float, float] | None] = {}
        self._modes: dict[int, str] = {}
        self._plan_key: Any = None
        self._map_version = -1
        self._markers: dict[str, Any] = {}  # the newest MarkerArray per topic

    # ------------------------------------------------------------------ set-up

    def setup(self) -> None:
        if self.agent_robot is None:
            self.bus.declare_alive = lambda: ""  # type: ignore[method-assign]  # an observer holds no token
        sc = self.scenario
        self.range_max = float(sc.wide.range) if sc is not None else float("inf")
        self.classes = list(sc.sensor_model.classes) if sc is not None else []
        self.dt = float(sc.world.dt) if sc is not None else 0.0
        self.ros = RosNode(self.bus.session, self.domain, self.extra.node_name)
        q = qos(self.depth)
        for t in (cv.CLOCK, cv.TF, cv.OBSTACLES, cv.TARGETS, cv.EVENTS):
            self.ros.publisher(t, cv.TOPICS[t], q)
        if sc is not None:
            for i in range(sc.robots.count):
                self._robot_pubs(i)
        run = self.run_id
        # the Ticks by a callback that wakes the worker; everything else into Zenoh ring channels (bounded,
        # the oldest dropped), which the worker drains without a Python call on Zenoh's threads per sample
        self._subs.append(self.bus.session.declare_subscriber(keys.tick(run), self._enqueue_fn("tick")))
        for kind, key in (("obs", keys.obs(run, "*")), ("report", keys.report(run, "*")), ("plan", keys.plan(run)),
                          ("map", keys.known_map(run)), ("done", keys.done(run))):
            sub = self.bus.session.declare_subscriber(key, zenoh.handlers.RingChannel(self.depth))
            self._subs.append(sub)
            self._rings.append((kind, sub))
        if self.agent_robot is not None:
            self.agent = RosAgent(self.bus, run, self.agent_robot, self.incarnation, sc)
            self.ros.subscribe(cv.topic(cv.CMD_VEL, self.agent_robot), cv.INBOUND[cv.CMD_VEL], q, self.agent.on_twist)
            self.agent.start()
        self.log.info("ROS 2 node %s in domain %d (zid %s), following %s", self.extra.node_name, self.domain,
                      self.ros.zid, wire.RMW_ZENOH_DESIGN)

    def _robot_pubs(self, i: int) -> None:
        q = qos(self.depth)
        for t in (cv.ODOM, cv.SCAN, cv.GOAL):
            name = cv.topic(t, i)
            if name not in self.ros.publishers:  # type: ignore[union-attr]
                self.ros.publisher(name, cv.TOPICS[t], q)  # type: ignore[union-attr]

    def _enqueue_fn(self, kind: str) -> Any:
        q, cv_, maxlen = self._q, self._cv, self.depth

        def on_sample(sample: Any) -> None:  # Zenoh's thread: append and return
            item = (kind, str(sample.key_expr), sample.payload.to_bytes())
            with cv_:
                if len(q) >= maxlen:
                    q.popleft()
                    self.dropped += 1
                q.append(item)
                cv_.notify()

        return on_sample

    def on_peer(self, peer: Peer, alive: bool) -> None:
        if peer.role in ("world", "coordinator", "agent") and not (peer.role == "agent" and self.agent is not None
                                                                  and peer.id == str(self.agent_robot)):
            text = f"{peer.role} {peer.id} (incarnation {peer.incarnation}) {'is live' if alive else 'lost'}"
            with self._cv:
                self._q.append(("event", "", text.encode()))
                self._cv.notify()

    # ------------------------------------------------------------------ the worker

    def loop(self) -> None:
        # coord/map is latched: ask once for what was published before our subscription
        for m in self.bus.query(keys.known_map(self.run_id), KnownMap, timeout=2.0):
            self._handle("map", keys.known_map(self.run_id), m.encode())
        while not self.stopping:
            with self._cv:
                while not self._q and not self.stopping:
                    self._cv.wait(0.2)
                items = list(self._q)
                self._q.clear()
            for kind, sub in self._rings:
                while (sample := sub.try_recv()) is not None:
                    items.append((kind, str(sample.key_expr), sample.payload.to_bytes()))
            for kind, key, payload in items:
                try:
                    self._handle(kind, key, payload)
                except MessageError as exc:
                    self.log.debug("skipped %s: %s", key, exc)
                except Exception:
                    self.log.exception("bridging %s failed", key)

    def _put(self, topic: str, msg: Any) -> None:
        self.ros.publishers[topic].put(msg)  # type: ignore[union-attr]
        self.published += 1

    def _put_cdr(self, topic: str, payload: bytes) -> None:
        self.ros.publishers[topic].put_cdr(payload)  # type: ignore[union-attr]
        self.published += 1

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        if kind == "event":
            self._put(cv.EVENTS, cv.event(payload.decode()))
            return
        msg = DECODERS[kind](payload, key)
        if kind == "obs":
            i = msg.robot
            if cv.topic(cv.ODOM, i) not in self.ros.publishers:  # type: ignore[union-attr]
                self._robot_pubs(i)
            self._put_cdr(cv.topic(cv.ODOM, i), cdr.odom(msg.t, i, msg.pose, msg.vel))
            self._put_cdr(cv.TF, cdr.tf(msg.t, [(i, msg.pose)]))
            if len(msg.scan_ranges):
                self._put_cdr(cv.topic(cv.SCAN, i), cdr.scan(msg.t, i, np.asarray(msg.scan_angles),
                                                             np.asarray(msg.scan_ranges), self.range_max))
        elif kind == "tick":
            self._put_cdr(cv.CLOCK, cdr.clock(msg.t))
            self._t = msg.t
            if msg.k % REPEAT == 0:  # the markers again, for a viewer that joined late (they are volatile)
                for topic, ma in self._markers.items():
                    self._put(topic, ma)
        elif kind == "report":
            self._report(msg)
        elif kind == "plan":
            pk = (msg.version, msg.classified)
            if pk != self._plan_key:
                self._plan_key = pk
                t = msg.k * self.dt if self.dt else self._now()  # the plan's tick
                ma = cv.targets(t, [(x.id, x.polygon, x.belief, x.classified) for x in msg.targets], self.classes)
                self._markers[cv.TARGETS] = ma
                self._put(cv.TARGETS, ma)
        elif kind == "map":
            if msg.version > self._map_version:
                self._map_version = msg.version
                ma = cv.obstacles(self._now(), [(o.id, o.polygon) for o in msg.obstacles])
                self._markers[cv.OBSTACLES] = ma
                self._put(cv.OBSTACLES, ma)
        elif kind == "done":
            self._put(cv.EVENTS, cv.event(f"done at tick {msg.k} ({msg.t:.1f} s): {msg.reason}, "
                                          f"{msg.classified} classified"))

    _t = 0.0

    def _now(self) -> float:
        return self._t

    def _report(self, r: Report) -> None:
        i = r.robot
        if r.goal is not None and r.goal != self._goals.get(i):
            self._goals[i] = r.goal
            if cv.topic(cv.GOAL, i) not in self.ros.publishers:  # type: ignore[union-attr]
                self._robot_pubs(i)
            self._put(cv.topic(cv.GOAL, i), cv.goal(self._now(), r.goal))
        if r.mode != self._modes.get(i):
            self._modes[i] = r.mode
            self._put(cv.EVENTS, cv.event(f"robot {i} mode {r.mode} at tick {r.k}"))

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
        self.log.info("published %d ROS messages, dropped %d hysense samples (queue %d)%s", self.published,
                      self.dropped, self.depth, extra)

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        p = argparse.ArgumentParser(prog="hysense node ros2", description=__doc__.split("\n")[0])
        add_node_args(p)
        g = p.add_argument_group("ros2")
        g.add_argument("--ros-domain", type=int, default=0, help="ROS_DOMAIN_ID of the topics (default 0)")
        g.add_argument("--node-name", default="hysense_bridge", help="the ROS node's name")
        g.add_argument("--queue", type=int, default=QUEUE, help="bounded queue of hysense samples (default 512)")
        g.add_argument("--agent", type=int, default=None, metavar="I",
                       help="also be robot I's agent, driven by /robotI/cmd_vel (no hysense agent for it)")
        ns = p.parse_args(argv)
        if ns.ros_domain < 0 or ns.ros_domain > 232:
            p.error(f"--ros-domain {ns.ros_domain}: expected 0..232")
        if ns.queue < 1:
            p.error("--queue: expected at least 1")
        from runtime.node import NodeArgs

        try:
            args = NodeArgs.from_namespace(ns)
        except ValueError as exc:
            p.error(str(exc))
        return profiled(cls(args, ns))


def main(argv: Sequence[str] | None = None) -> int:
    return Bridge.main(argv)

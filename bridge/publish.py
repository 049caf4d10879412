"""The bridge's ROS 2 side: one ROS node in the graph, with publishers and subscriptions on the rmw_zenoh wire.

:class:`RosNode` holds the node's liveliness token; :meth:`RosNode.publisher` declares a Zenoh
publisher on a topic's data key (congestion control DROP: a slow or stuck ROS subscriber loses samples,
it never makes the bridge wait) together with its ``MP`` token; :meth:`RosPublisher.put` sends a
message in CDR with the 33-byte attachment (its sequence numbers start at 1 and grow by one per put).
A TRANSIENT_LOCAL publisher is declared as rmw_zenoh_cpp's ``PublisherData::make`` declares one: a
zenoh-ext AdvancedPublisher with a cache of ``depth`` samples (what a late subscriber's history query
gets), publisher detection (so that such a subscriber finds it), and, being reliable, sample-miss
detection by a sporadic heartbeat every 500 ms. The session needs no timestamping for it (checked with
eclipse-zenoh 1.10: a late AdvancedSubscriber with history gets the cached sample and its attachment).
:meth:`RosNode.subscribe` declares a subscription (``MS`` token) whose callback gets the decoded
message. Everything is on the session it is given (the bridge's hysense bus session).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext

from hysense.bridge import wire

log = logging.getLogger("hysense.bridge")
HEARTBEAT = 0.5  # s: rmw_zenoh_cpp's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD (500 ms)


class RosPublisher:
    """A ROS 2 publisher of one topic (thread-safe ``put``)."""

    def __init__(self, session: zenoh.Session, key: str, token: str, typename: str, qos: wire.Qos | None = None):
        self.key = key
        self.token = token
        self.typename = typename
        self.gid = wire.gid_of(token)
        self.seq = 0
        self.sent = 0
        self._lock = threading.Lock()
        q = qos or wire.Qos()
        self.latched = q.durability == wire.TRANSIENT_LOCAL
        if self.latched:
            self._pub: Any = zenoh.ext.declare_advanced_publisher(
                session, key, congestion_control=zenoh.CongestionControl.DROP,
                cache=zenoh.ext.CacheConfig(q.depth), publisher_detection=True,
                sample_miss_detection=(zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT)
                                       if q.reliability == wire.RELIABLE else None))
        else:
            self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._token = session.liveliness().declare_token(token)

    def put(self, msg: Any) -> None:
        self.put_cdr(wire.to_cdr(msg, self.typename))

    def put_cdr(self, payload: bytes) -> None:
        """Send ``payload``, already CDR with its header (bridge/cdr.py)."""
        with self._lock:
            self.seq += 1
            att = wire.attachment(self.seq, time.time_ns(), self.gid)
            self._pub.put(payload, attachment=att)
            self.sent += 1

    def close(self) -> None:
        for ent in (self._token, self._pub):
            try:
                ent.undeclare()
            except Exception as exc:  # the session may be closed already
                log.debug("undeclare %s: %s", self.key, exc)


class RosNode:
    """One ROS 2 node (``NN`` token) on ``session``, in domain ``domain``, namespace ``/``."""

    def __init__(self, session: zenoh.Session, domain: int, name: str, nid: int = 0):
        self.session = session
        self.domain = int(domain)
        self.name = name
        self.nid = nid
        self.zid = str(session.info.zid())
        self._next_eid = nid + 1
        self.publishers: dict[str, RosPublisher] = {}
        self._entities: list[Any] = [session.liveliness().declare_token(
            wire.node_token(self.domain, self.zid, nid, name))]

    def _eid(self) -> int:
        eid, self._next_eid = self._next_eid, self._next_eid + 1
        return eid

    def publisher(self, topic: str, typename: str, qos: wire.Qos) -> RosPublisher:
        pub = self.publishers.get(topic)
        if pub is None:
            token = wire.entity_token("MP", self.domain, self.zid, self.nid, self._eid(), self.name, topic,
                                      typename, qos)
            pub = self.publishers[topic] = RosPublisher(self.session, wire.data_key(self.domain, topic, typename),
                                                        token, typename, qos)
        return pub

    def subscribe(self, topic: str, typename: str, qos: wire.Qos, handler: Callable[[Any], None]) -> None:
        """``handler(message)`` for every sample on ``topic`` that decodes (on Zenoh's thread)."""
        key = wire.data_key(self.domain, topic, typename)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = wire.from_cdr(sample.payload.to_bytes(), typename)
            except Exception as exc:
                log.warning("%s: a sample that is not %s in CDR: %s", topic, typename, exc)
                return
            try:
                handler(msg)
            except Exception:
                log.exception("%s: handler failed", topic)

        self._entities.append(self.session.declare_subscriber(key, on_sample))
        token = wire.entity_token("MS", self.domain, self.zid, self.nid, self._eid(), self.name, topic, typename, qos)
        self._entities.append(self.session.liveliness().declare_token(token))

    def close(self) -> None:
        for pub in self.publishers.values():
            pub.close()
        for ent in self._entities:
            try:
                ent.undeclare()
            except Exception as exc:
                log.debug("undeclare: %s", exc)
        self._entities = []

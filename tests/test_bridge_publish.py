"""bridge/publish.py on a real Zenoh router (in this process, loopback, a free port): a TRANSIENT_LOCAL
publisher's newest sample reaches a subscriber that joins after it was published, as rmw_zenoh_cpp's
TRANSIENT_LOCAL subscription asks for it (a zenoh-ext AdvancedSubscriber with history)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from hysense.bridge import convert as cv
from hysense.bridge import wire
from hysense.bridge.publish import RosNode

zenoh = pytest.importorskip("zenoh")


def _open(mode: str, ep: str) -> Any:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", f'"{mode}"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", f'["{ep}"]')
    return zenoh.open(cfg)


@pytest.fixture()
def sessions() -> Any:
    from hysense.launch.run import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _open("router", ep)
    pub_s, sub_s = _open("client", ep), _open("client", ep)
    try:
        yield pub_s, sub_s
    finally:
        for s in (sub_s, pub_s, router):
            s.close()


def test_a_late_subscriber_gets_the_cached_sample_of_a_transient_local_publisher(sessions: Any) -> None:
    import zenoh.ext

    pub_s, sub_s = sessions
    node = RosNode(pub_s, 0, "latched_test")
    qos = wire.Qos(durability=wire.TRANSIENT_LOCAL, depth=1)
    pub = node.publisher(cv.EVENTS, cv.TOPICS[cv.EVENTS], qos)
    assert pub.latched and pub.token.endswith("/:1:,1:,:,:,,")  # durability 1 (TRANSIENT_LOCAL) in its token
    for text in ("one", "two", "three"):
        pub.put(cv.event(text))
    time.sleep(0.5)  # published and gone by: nothing is published after this
    got: list[tuple[int, bytes, str]] = []
    arrived = threading.Event()

    def on_sample(s: Any) -> None:
        seq, _ts, gid = wire.parse_attachment(s.attachment.to_bytes())
        got.append((seq, gid, wire.from_cdr(s.payload.to_bytes(), cv.TOPICS[cv.EVENTS]).data))
        arrived.set()

    key = wire.data_key(0, cv.EVENTS, cv.TOPICS[cv.EVENTS])
    t0 = time.perf_counter()
    sub = zenoh.ext.declare_advanced_subscriber(
        sub_s, key, on_sample, history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True)
    try:
        assert arrived.wait(10.0), "the late subscriber got nothing"
        waited = time.perf_counter() - t0
        t1 = time.perf_counter()
        list(sub_s.liveliness().get("@ros2_lv/**", timeout=5.0))  # one round trip through the router
        rtt = time.perf_counter() - t1
        print(f"cached sample after {waited * 1e3:.1f} ms; a liveliness query's round trip {rtt * 1e3:.1f} ms")
        assert got[0] == (3, pub.gid, "three")  # the newest, with its own attachment (sequence number 3)
    finally:
        sub.undeclare()
        node.close()


def test_a_volatile_publisher_is_a_plain_publisher(sessions: Any) -> None:
    pub_s, _ = sessions
    node = RosNode(pub_s, 0, "volatile_test")
    try:
        pub = node.publisher(cv.CLOCK, cv.TOPICS[cv.CLOCK], wire.Qos(depth=5))
        assert not pub.latched and isinstance(pub._pub, zenoh.Publisher)  # noqa: SLF001
        assert pub.gid == wire.gid_of(pub.token)
    finally:
        node.close()

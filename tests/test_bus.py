"""The Zenoh bus itself: pub/sub through a router, runs kept apart, rejection of bad payloads (counted,
logged at most once a second per key), handler errors, liveliness, queries, the Zenoh configuration
and peer mode. Bus faults: tests/test_bus_faults.py; the router and node processes:
tests/test_node_process.py."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import pytest
import zenoh

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig, Peer
from hysense.runtime.messages import AgentLog, Command, Control, Measurement, ObstacleInfo, TargetInfo
from hysense.runtime.zconfig import make_zenoh_config
from tests.buskit import Inbox, delivers, open_bus, subscribed
from tests.helpers import free_endpoint, router, run_id, wait_until


@pytest.fixture
def ep() -> Iterator[str]:
    with router() as endpoint:
        yield endpoint


def test_pubsub_between_two_sessions_through_router(ep: str) -> None:
    run = run_id()
    a, b = open_bus(run, ep, "agent", "0"), open_bus(run, ep, "world", "0")
    try:
        inbox = Inbox()
        b.subscribe(keys.cmd(run, "*"), Command, inbox)
        assert subscribed(a, keys.cmd(run, 0))
        sent = [Command(k=k, robot=0, incarnation=1, v=0.1 * k, w=-0.2) for k in range(20)]
        pub = a.publisher(keys.cmd(run, 0))
        for m in sent[:10]:
            pub.put(m)
        for m in sent[10:]:
            a.put(keys.cmd(run, 0), m)
        assert inbox.wait(20)
        assert [m for _, m in inbox.items] == sent  # in order, nothing lost (BLOCK)
        assert {k for k, _ in inbox.items} == {keys.cmd(run, 0)}
    finally:
        a.close()
        b.close()


def test_other_runs_do_not_mix(ep: str) -> None:
    run1, run2 = run_id(), run_id()
    a, b = open_bus(run1, ep), open_bus(run2, ep)
    try:
        inbox = Inbox()
        b.subscribe(keys.cmd(run2, "*"), Command, inbox)
        assert subscribed(b, keys.cmd(run2, 0))
        a.put(keys.cmd(run1, 0), Command(1, 0, 1, 0.0, 0.0))
        b.put(keys.cmd(run2, 0), Command(2, 0, 1, 0.0, 0.0))
        assert inbox.wait(1)
        time.sleep(0.1)  # give a stray message from run1 the chance to show up
        assert [m.k for _, m in inbox.items] == [2]  # type: ignore[attr-defined]
    finally:
        a.close()
        b.close()


def test_bad_payload_counted_never_delivered_next_good_one_delivered(ep: str) -> None:
    run = run_id()
    a, b = open_bus(run, ep), open_bus(run, ep, "world")
    try:
        inbox = Inbox()
        key = keys.cmd(run, 3)
        b.subscribe(keys.cmd(run, "*"), Command, inbox)
        assert subscribed(a, key)
        a.put(key, b"\xc1 not msgpack")
        a.put(key, Control(cmd="shutdown"))  # valid msgpack, wrong message
        a.put(key, b'\x82\xa1k\x01\xa2_v\x01')  # a map with missing fields
        good = Command(k=9, robot=3, incarnation=2, v=0.5, w=0.0)
        a.put(key, good)
        assert inbox.wait(1)
        assert wait_until(lambda: b.rejected.get(key) == 3)
        assert inbox.items == [(key, good)]
    finally:
        a.close()
        b.close()


def test_handler_that_raises_does_not_stop_delivery(ep: str) -> None:
    run = run_id()
    a, b = open_bus(run, ep), open_bus(run, ep, "world")
    try:
        seen: list[int] = []

        def flaky(key: str, msg: Command) -> None:
            seen.append(msg.k)
            if msg.k == 0:
                raise RuntimeError("boom")

        key = keys.cmd(run, 0)
        b.subscribe(key, Command, flaky)
        assert subscribed(a, key)
        a.put(key, Command(0, 0, 1, 0.0, 0.0))
        a.put(key, Command(1, 0, 1, 0.0, 0.0))
        assert wait_until(lambda: seen == [0, 1])
        assert b.handler_errors == {key: 1}
    finally:
        a.close()
        b.close()


def test_liveliness_appear_and_vanish(ep: str) -> None:
    run = run_id()
    watcher = open_bus(run, ep, "launch", "0", 1)
    events: list[tuple[Peer, bool]] = []
    try:
        watcher.watch_alive(lambda p, alive: events.append((p, alive)))
        agent = open_bus(run, ep, "agent", "2", 7)
        key = agent.declare_alive()
        assert key == f"hs/{run}/alive/agent/2/7"
        me = Peer("agent", "2", 7)
        assert wait_until(lambda: watcher.live("agent") == [me])
        assert watcher.newest("agent", 2) == me
        # a late watcher gets the existing token replayed (history)
        late: list[tuple[Peer, bool]] = []
        watcher.watch_alive(lambda p, alive: late.append((p, alive)))
        assert late == [(me, True)]
        agent.close()
        assert wait_until(lambda: watcher.live("agent") == [], timeout=3.0)
        assert events == [(me, True), (me, False)]
        assert late == [(me, True), (me, False)]
    finally:
        watcher.close()


def test_liveliness_history_sees_tokens_declared_before_the_bus(ep: str) -> None:
    run = run_id()
    world = open_bus(run, ep, "world", "0", 3)
    try:
        world.declare_alive()
        observer = open_bus(run, ep, "coordinator", "0", 1)
        try:
            assert observer.wait_live(lambda ps: Peer("world", "0", 3) in ps, timeout=5.0)
            assert not observer.wait_live(lambda ps: len(ps) > 5, timeout=0.05)
        finally:
            observer.close()
    finally:
        world.close()


def _big_log(n: int) -> AgentLog:
    ms = [Measurement(id=(1, i), robot=1, target=i % 37, sensor="wide" if i % 3 else "accurate",
                      z=i % 3, condition=i % 2, k=i, t=i * 0.1) for i in range(n)]
    obs = [ObstacleInfo(id=i, polygon=[(0.0, 0.0), (1.0, 0.0), (float(i), 1.0)]) for i in range(50)]
    tgs = [TargetInfo(id=i, polygon=[(0.0, 0.0), (1.0, 0.0), (0.5, 1.0)], z_range=(0.0, 0.5)) for i in range(20)]
    return AgentLog(robot=1, incarnation=4, measurements=ms, obstacles=obs, targets=tgs)


def test_query_serve_large_agent_log(ep: str) -> None:
    run = run_id()
    agent, coord = open_bus(run, ep, "agent", "1"), open_bus(run, ep, "coordinator")
    try:
        big = _big_log(40_000)
        assert len(big.encode()) > 2_500_000  # a few MB, as in a long run
        asked: list[int] = []

        def handler() -> AgentLog:
            asked.append(1)
            return big

        agent.serve(keys.log(run, 1), handler)
        # the queryable may take a moment to be known by the router: retry until it answers
        replies: list[AgentLog] = []
        assert wait_until(lambda: bool(replies.extend(coord.query(keys.log(run, 1), AgentLog, 10.0))
                                       or replies), timeout=15.0, interval=0.05)
        got = replies[0]
        assert (got.robot, got.incarnation) == (1, 4)
        assert got == big
        assert got.encode() == big.encode()
        keyed = coord.query_keyed(keys.log(run, "*"), AgentLog, timeout=10.0)
        assert [k for k, _ in keyed] == [keys.log(run, 1)]
        assert agent.rejected == {}
        # a query is a read: one that carries data gets the same answer, and its data is counted, unread
        raw = list(coord.session.get(keys.log(run, 1), payload=b"since=0", timeout=10.0))
        assert [AgentLog.decode(r.ok.payload.to_bytes(), "") for r in raw if r.ok is not None] == [big]
        assert agent.rejected == {f"{keys.log(run, 1)} (query payload)": 1}
    finally:
        agent.close()
        coord.close()


def test_query_without_queryable_and_failing_queryable(ep: str) -> None:
    run = run_id()
    a, b = open_bus(run, ep), open_bus(run, ep, "world")
    try:
        assert a.query(keys.truth(run), AgentLog, timeout=1.0) == []

        called: list[int] = []

        def broken() -> AgentLog:
            called.append(1)
            raise RuntimeError("truth not ready")

        b.serve(keys.truth(run), broken)
        b.serve(keys.log(run, 5), lambda: b"\x93garbage")
        truth = keys.truth(run)
        # until the router knows the queryable a query is simply empty: ask until the handler runs
        assert wait_until(lambda: a.query(truth, AgentLog, timeout=2.0) == [] and called,
                          timeout=10.0, interval=0.05)
        errors = a.query_errors.get(truth, 0)
        assert a.query(truth, AgentLog, timeout=2.0) == []  # the handler's failure is an error reply
        assert a.query_errors[truth] == errors + 1 and len(called) >= 2
        assert wait_until(lambda: a.query(keys.log(run, 5), AgentLog, timeout=2.0) == []
                          and a.rejected.get(keys.log(run, 5), 0) >= 1, timeout=10.0, interval=0.05)
    finally:
        a.close()
        b.close()


def test_rejections_are_logged_at_most_once_per_key_per_second(caplog: pytest.LogCaptureFixture) -> None:
    import logging

    from hysense.runtime.bus import RateLimitedLog

    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("hysense.test.rl"), period=1.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="hysense.test.rl"):
        written = []
        for i in range(30):  # 30 bad messages on key a within 0.3 s, and one on key b
            now[0] = i * 0.01
            written.append(rl(logging.WARNING, "a", "rejected %d", i))
        assert rl(logging.WARNING, "b", "rejected b")
        now[0] = 1.2
        assert rl(logging.WARNING, "a", "rejected later")
    assert written == [True] + [False] * 29
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["rejected 0", "rejected b", "rejected later (29 more suppressed)"]


def test_unknown_zenoh_endpoint_is_a_bus_error() -> None:
    with pytest.raises(zenoh.ZError):
        Bus(BusConfig(run_id(), connect=[free_endpoint()], connect_timeout_ms=0), "agent", "0", 1)


def test_closed_bus_refuses_work(ep: str) -> None:
    bus = open_bus(run_id(), ep)
    bus.close()
    bus.close()  # idempotent
    with pytest.raises(RuntimeError):
        bus.subscribe("hs/x/**", Command, lambda k, m: None)


# ---------------------------------------------------------------------------- config


def test_zenoh_config_defaults() -> None:
    zc = make_zenoh_config(BusConfig("r", connect=["tcp/127.0.0.1:1234"]))
    assert json.loads(zc.get_json("mode")) == "client"
    assert json.loads(zc.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1234"]
    assert json.loads(zc.get_json("scouting/multicast/enabled")) is False
    assert json.loads(zc.get_json("transport/link/tx/lease")) == 1000
    peer = make_zenoh_config(BusConfig("r", connect=["tcp/127.0.0.1:1234"], mode="peer"))
    assert json.loads(peer.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(peer.get_json("scouting/gossip/enabled")) is True


def test_zenoh_config_file_merged_over_defaults(tmp_path: object) -> None:
    from pathlib import Path

    f = Path(str(tmp_path)) / "z.json5"
    f.write_text("""{
      // a remote router with a password
      connect: { endpoints: ["tcp/10.1.2.3:7447"] },
      transport: { link: { tx: { lease: 3000 } }, auth: { usrpwd: { user: "robot", password: "pw" } } },
    }""")
    zc = make_zenoh_config(BusConfig("r", zenoh_config=f))
    assert json.loads(zc.get_json("connect/endpoints")) == ["tcp/10.1.2.3:7447"]  # the file's
    assert json.loads(zc.get_json("transport/link/tx/lease")) == 3000  # the file wins
    assert json.loads(zc.get_json("transport/auth/usrpwd/user")) == "robot"
    assert json.loads(zc.get_json("scouting/multicast/enabled")) is False  # ours where the file is silent
    explicit = make_zenoh_config(BusConfig("r", zenoh_config=f, connect=["tcp/127.0.0.1:9"]))
    assert json.loads(explicit.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]  # CLI wins


def test_peer_mode_meshes_directly(ep: str) -> None:
    run = run_id()
    a = open_bus(run, ep, "agent", "0", mode="peer")
    b = open_bus(run, ep, "agent", "1", mode="peer")
    try:
        assert wait_until(lambda: b.session.zid() in list(a.session.info.peers_zid()), timeout=5.0)
        assert delivers(a, b, run)
    finally:
        a.close()
        b.close()

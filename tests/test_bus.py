"""The Zenoh bus: pub/sub through a router, rejection of bad payloads, liveliness, queries, faults,
config merging, the router process and the node lifecycle."""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig, Peer
from hysense.runtime.faults import FaultInjector, FaultSpecError, parse_fault, parse_faults
from hysense.runtime.messages import AgentLog, Command, Control, Measurement, ObstacleInfo, TargetInfo
from hysense.runtime.node import Node
from hysense.runtime.zconfig import make_zenoh_config
from tests.helpers import Children, free_endpoint, router, run_id, stop, wait_until


@pytest.fixture
def ep() -> Iterator[str]:
    with router() as endpoint:
        yield endpoint


def _bus(run: str, ep: str, role: str = "agent", node_id: str = "0", inc: int = 1, **kw: object) -> Bus:
    return Bus(BusConfig(run, connect=[ep], **kw), role, node_id, inc)  # type: ignore[arg-type]


class Inbox:
    """Collects (key, msg) from a handler; wait(n) blocks (bounded) until n have arrived."""

    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []
        self._cv = threading.Condition()

    def __call__(self, key: str, msg: object) -> None:
        with self._cv:
            self.items.append((key, msg))
            self._cv.notify_all()

    def wait(self, n: int, timeout: float = 5.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: len(self.items) >= n, timeout)


def _subscribed(pub_bus: Bus, key: str) -> bool:
    """Wait until a publisher on ``key`` sees a matching subscriber (no sleep-and-hope)."""
    pub = pub_bus.session.declare_publisher(key)
    try:
        return wait_until(lambda: pub.matching_status.matching, timeout=5.0)
    finally:
        pub.undeclare()


def test_pubsub_between_two_sessions_through_router(ep: str) -> None:
    run = run_id()
    a, b = _bus(run, ep, "agent", "0"), _bus(run, ep, "world", "0")
    try:
        inbox = Inbox()
        b.subscribe(keys.cmd(run, "*"), Command, inbox)
        assert _subscribed(a, keys.cmd(run, 0))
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
    a, b = _bus(run1, ep), _bus(run2, ep)
    try:
        inbox = Inbox()
        b.subscribe(keys.cmd(run2, "*"), Command, inbox)
        assert _subscribed(b, keys.cmd(run2, 0))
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
    a, b = _bus(run, ep), _bus(run, ep, "world")
    try:
        inbox = Inbox()
        key = keys.cmd(run, 3)
        b.subscribe(keys.cmd(run, "*"), Command, inbox)
        assert _subscribed(a, key)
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
    a, b = _bus(run, ep), _bus(run, ep, "world")
    try:
        seen: list[int] = []

        def flaky(key: str, msg: Command) -> None:
            seen.append(msg.k)
            if msg.k == 0:
                raise RuntimeError("boom")

        key = keys.cmd(run, 0)
        b.subscribe(key, Command, flaky)
        assert _subscribed(a, key)
        a.put(key, Command(0, 0, 1, 0.0, 0.0))
        a.put(key, Command(1, 0, 1, 0.0, 0.0))
        assert wait_until(lambda: seen == [0, 1])
        assert b.handler_errors == {key: 1}
    finally:
        a.close()
        b.close()


def test_liveliness_appear_and_vanish(ep: str) -> None:
    run = run_id()
    watcher = _bus(run, ep, "launch", "0", 1)
    events: list[tuple[Peer, bool]] = []
    try:
        watcher.watch_alive(lambda p, alive: events.append((p, alive)))
        agent = _bus(run, ep, "agent", "2", 7)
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
    world = _bus(run, ep, "world", "0", 3)
    try:
        world.declare_alive()
        observer = _bus(run, ep, "coordinator", "0", 1)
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
    agent, coord = _bus(run, ep, "agent", "1"), _bus(run, ep, "coordinator")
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
    a, b = _bus(run, ep), _bus(run, ep, "world")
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


# ---------------------------------------------------------------------------- faults


def test_fault_specs_parse_and_launcher_kinds_are_ignored() -> None:
    assert parse_fault("drop:robot/*/report:0.25") is not None
    rules = parse_faults(["kill:agent:1@30", "drop:robot/*/report:0.25", "delay:coord/**:150",
                          "duplicate:robot/0/cmd:1"])
    assert [(r.kind, r.pattern, r.value) for r in rules] == [
        ("drop", "robot/*/report", 0.25), ("delay", "coord/**", 150.0), ("duplicate", "robot/0/cmd", 1.0)]
    for bad in ("drop:robot/*/report:1.5", "drop:robot/*/report", "delay:x:-3", "drop::0.1",
                "duplicate:robot/0/cmd:often"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)


def _sent_through(inj: FaultInjector, key: str, n: int) -> list[bytes]:
    out: list[bytes] = []
    kf = inj.for_key(key)
    assert kf is not None
    for i in range(n):
        kf.apply(i.to_bytes(4, "little"), out.append)
    return out


def _binomial_ok(count: int, n: int, p: float) -> bool:
    sd = (n * p * (1 - p)) ** 0.5
    return abs(count - n * p) <= 5 * sd


def test_drop_statistics_and_seeded_repeatability() -> None:
    run = "r1"
    n = 4000
    inj = FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=11)
    out = _sent_through(inj, keys.report(run, 2), n)
    assert _binomial_ok(n - len(out), n, 0.3)
    assert inj.for_key(keys.cmd(run, 2)) is None  # not matched: untouched
    assert inj.for_key(keys.report(run, 2)).stats.dropped == n - len(out)  # type: ignore[union-attr]
    again = _sent_through(FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=11),
                          keys.report(run, 2), n)
    assert again == out  # same seed, same messages lost
    other = _sent_through(FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=12),
                          keys.report(run, 2), n)
    assert other != out


def test_duplicate_statistics() -> None:
    n = 4000
    inj = FaultInjector.from_specs(["duplicate:robot/0/cmd:0.2"], "r1", seed=3)
    out = _sent_through(inj, keys.cmd("r1", 0), n)
    assert _binomial_ok(len(out) - n, n, 0.2)
    assert sorted(set(out)) == sorted(i.to_bytes(4, "little") for i in range(n))  # every one at least once
    always = _sent_through(FaultInjector.from_specs(["duplicate:robot/0/cmd:1"], "r1"), keys.cmd("r1", 0), 10)
    assert len(always) == 20


def test_delay_never_early_and_keeps_order() -> None:
    inj = FaultInjector.from_specs(["delay:coord/plan:80"], "r1", seed=0)
    arrived: list[tuple[bytes, float]] = []
    done = threading.Event()

    def send(b: bytes) -> None:
        arrived.append((b, time.monotonic()))
        if len(arrived) == 5:
            done.set()

    kf = inj.for_key(keys.plan("r1"))
    assert kf is not None
    sent_at = []
    try:
        for i in range(5):
            sent_at.append(time.monotonic())
            kf.apply(bytes([i]), send)
        assert inj.pending() >= 1  # queued on the timer thread, the caller went on
        assert done.wait(10.0)
        assert [b for b, _ in arrived] == [bytes([i]) for i in range(5)]
        assert all(t - s >= 0.080 for (_, t), s in zip(arrived, sent_at, strict=True))
    finally:
        inj.close()


def test_bus_faults_on_the_publishing_side(ep: str) -> None:
    run = run_id()
    faulty = Bus(BusConfig(run, connect=[ep], faults=["drop:robot/*/report:0.5", "delay:robot/0/cmd:300",
                                                      "kill:agent:0@5"], fault_seed=7), "agent", "0", 1)
    rx = _bus(run, ep, "coordinator")
    try:
        from hysense.runtime.messages import Report

        reports, cmds, events = Inbox(), Inbox(), Inbox()
        rx.subscribe(keys.report(run, 0), Report, reports)
        rx.subscribe(keys.cmd(run, 0), Command, cmds)
        rx.subscribe(keys.control(run), Control, events)  # an unaffected key
        assert all(_subscribed(faulty, k) for k in (keys.report(run, 0), keys.cmd(run, 0), keys.control(run)))
        n = 400
        for k in range(n):
            faulty.put(keys.report(run, 0), Report(k=k, robot=0, incarnation=1, pose=(0.0, 0.0, 0.0),
                                                  vel=(0.0, 0.0), mode="explore", distance=0.0,
                                                  new_obstacles=[], new_targets=[], measurements=[]))
        faulty.put(keys.cmd(run, 0), Command(0, 0, 1, 0.0, 0.0))
        assert faulty.faults.pending() == 1  # the delayed command waits on the timer thread
        faulty.put(keys.control(run), Control(cmd="shutdown"))
        assert events.wait(1) and cmds.wait(1, timeout=10.0)
        stats = faulty.faults.stats()[keys.report(run, 0)]
        assert reports.wait(n - stats.dropped, timeout=10.0)
        time.sleep(0.1)
        assert len(reports.items) == n - stats.dropped
        assert _binomial_ok(stats.dropped, n, 0.5)
    finally:
        faulty.close()
        rx.close()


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
    a = _bus(run, ep, "agent", "0", mode="peer")
    b = _bus(run, ep, "agent", "1", mode="peer")
    try:
        assert wait_until(lambda: b.session.zid() in list(a.session.info.peers_zid()), timeout=5.0)
        inbox = Inbox()
        b.subscribe(keys.cmd(run, 0), Command, inbox)
        assert _subscribed(a, keys.cmd(run, 0))
        a.put(keys.cmd(run, 0), Command(1, 0, 1, 0.0, 0.0))
        assert inbox.wait(1)
    finally:
        a.close()
        b.close()


def test_closed_bus_refuses_work(ep: str) -> None:
    bus = _bus(run_id(), ep)
    bus.close()
    bus.close()  # idempotent
    with pytest.raises(RuntimeError):
        bus.subscribe("hs/x/**", Command, lambda k, m: None)


# ---------------------------------------------------------------------------- processes


def test_router_process_serves_and_stops_cleanly() -> None:
    endpoint = free_endpoint()
    run = run_id()
    with Children() as kids:
        rp = kids.spawn(["-m", "hysense.runtime.router", "--listen", endpoint])
        assert rp.stdout is not None
        line = rp.stdout.readline().decode()
        assert line.strip() == f"ready {endpoint}", kids.stderr(rp)
        a, b = _bus(run, endpoint), _bus(run, endpoint, "world")
        try:
            inbox = Inbox()
            b.subscribe(keys.cmd(run, 0), Command, inbox)
            assert _subscribed(a, keys.cmd(run, 0))
            a.put(keys.cmd(run, 0), Command(1, 0, 1, 0.0, 0.0))
            assert inbox.wait(1)
        finally:
            a.close()
            b.close()
        assert stop(rp) == 0


def _node_cmd(run: str, ep: str, *extra: str) -> list[str]:
    return ["-c", "import sys; from hysense.runtime.node import Node; sys.exit(Node.main())",
            "--run", run, "--connect", ep, "--no-record", "--incarnation", "5", *extra]


def test_node_lifecycle_control_shutdown(ep: str) -> None:
    run = run_id()
    launcher = _bus(run, ep, "launch", "0", 1)
    try:
        with Children() as kids:
            p = kids.spawn(_node_cmd(run, ep, "--id", "4"))
            assert launcher.wait_live(lambda ps: Peer("node", "4", 5) in ps, timeout=20.0), kids.stderr(p)
            launcher.put(keys.control(run), Control(cmd="shutdown", reason="test"))
            assert p.wait(10.0) == 0, kids.stderr(p)
            assert wait_until(lambda: launcher.live("node") == [], timeout=3.0)
            assert "shutdown requested: test" in kids.stderr(p)
    finally:
        launcher.close()


def test_node_exits_on_sigterm_and_when_launcher_vanishes(ep: str) -> None:
    run = run_id()
    launcher = _bus(run, ep, "launch", "0", 1)
    watcher = _bus(run, ep, "world", "0", 1)
    try:
        launcher.declare_alive()
        with Children() as kids:
            term = kids.spawn(_node_cmd(run, ep, "--id", "1"))
            orphan = kids.spawn(_node_cmd(run, ep, "--id", "2", "--launcher-token"))
            assert watcher.wait_live(lambda ps: {Peer("node", "1", 5), Peer("node", "2", 5)} <= set(ps),
                                     timeout=20.0), kids.stderr(term) + kids.stderr(orphan)
            assert stop(term, signal.SIGTERM) == 0, kids.stderr(term)
            launcher.close()  # the launcher dies: its token vanishes
            assert orphan.wait(Node.LAUNCHER_GRACE + 10.0) == 0, kids.stderr(orphan)
            assert "launcher token vanished" in kids.stderr(orphan)
    finally:
        launcher.close()
        watcher.close()


def test_node_refuses_a_bad_fault_spec() -> None:
    run = run_id()
    with Children() as kids:
        bad = kids.spawn(_node_cmd(run, free_endpoint(), "--fault", "drop:robot/*/cmd:2"))
        assert bad.wait(20.0) == 2, kids.stderr(bad)
        assert "probability '2' is out of range" in kids.stderr(bad)


def test_unknown_zenoh_endpoint_is_a_bus_error() -> None:
    with pytest.raises(zenoh.ZError):
        Bus(BusConfig(run_id(), connect=[free_endpoint()], connect_timeout_ms=0), "agent", "0", 1)


# ---------------------------------------------------------------------------- recording


def _rrd_summary(path: object) -> tuple[list[tuple[str, str]], set[str], set[str]]:
    from rerun.chunk import RrdReader

    rd = RrdReader(str(path))
    stores = [(e.application_id, e.recording_id) for e in rd.recordings()]
    entities, columns = set(), set()
    for c in rd.store().stream().to_chunks():
        entities.add(str(c.entity_path))
        columns.update(c.to_record_batch().schema.names)
    return stores, entities, columns


def test_recording_file_ids_and_timelines(tmp_path: object) -> None:
    """A process records to DIR/rrd/{role}-{id}-{inc}.hsrec; rendered (here at close, as a node
    started by hand does) it is one recording with the run's ids, the timelines and the process."""
    from hysense.runtime.recording import capture_path, close_recording, open_recording, rrd_path
    from hysense.runtime.records import AgentPose

    rec = open_recording("run-7", "agent", "2", 11, tmp_path, render_at_close=True)
    assert rec and rec.path == capture_path(tmp_path, "agent", "2", 11)
    assert rec.path.name == "agent-2-11.hsrec" and rec.path.parent.name == "rrd"
    rec.write_all(AgentPose(k, 0.1 * k, 2, float(k), 0.0, "explore") for k in range(5))
    close_recording(rec)
    close_recording(rec)  # twice is harmless
    stores, entities, columns = _rrd_summary(rrd_path(tmp_path, "agent", "2", 11))
    assert stores == [("hysense", "run-7")]  # same app id and recording id in every process: one recording
    assert {"/robots/2/position", "/processes/agent/2/11"} <= entities
    assert {"tick", "sim_time", "Points2D:positions"} <= columns


def test_disabled_recording_is_a_falsy_noop(tmp_path: object) -> None:
    from hysense.runtime.recording import NullRecording, close_recording, open_recording

    for rec in (open_recording("r", "world", 0, 1, tmp_path, enabled=False),
                open_recording("r", "world", 0, 1, None)):
        assert isinstance(rec, NullRecording) and not rec and not rec.is_enabled()
        assert rec.write(object()) is None
        assert rec.write_all([object()]) is None
        close_recording(rec)
    from pathlib import Path

    assert not (Path(str(tmp_path)) / "rrd").exists()


def test_node_with_out_writes_a_complete_recording(ep: str, tmp_path: object) -> None:
    run = run_id()
    launcher = _bus(run, ep, "launch", "0", 1)
    try:
        with Children() as kids:
            cmd = [a for a in _node_cmd(run, ep, "--id", "3") if a != "--no-record"]
            p = kids.spawn([*cmd, "--out", str(tmp_path)])
            assert launcher.wait_live(lambda ps: Peer("node", "3", 5) in ps, timeout=20.0), kids.stderr(p)
            assert stop(p, signal.SIGINT) == 0, kids.stderr(p)
        from pathlib import Path

        path = Path(str(tmp_path)) / "rrd" / "node-3-5.rrd"
        stores, _, _ = _rrd_summary(path)
        assert stores == [("hysense", run)]
    finally:
        launcher.close()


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

"""``--secure``: credentials and the router's access-control policy (issue 8, item 5).

A router runs as its own process (``python -m runtime.router``) from the configuration that
``launch.secure.make_credentials`` writes, on a free loopback port; sessions join it with the
generated per-process files, exactly as the nodes do (``Bus`` with ``--zenoh-config``).

Refusals are checked without sleeping: a sender's forbidden put is followed by an allowed one (a
marker) on the same session; the observer's subscription gets both in order if both pass the router,
so once the marker has arrived a forbidden put that was let through would have arrived before it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import stat
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from launch import rogue
from launch.secure import DICTIONARY, ROUTER_FILE, make_credentials, subjects, username
from runtime import keys
from runtime.bus import Bus, BusConfig
from runtime.messages import Command, Control, Done, KnownMap, Plan, Status, Tick
from runtime.repair import Sender, serve
from tests import launchkit as lk
from tests.helpers import Children, free_endpoint, run_id, wait_until

pytestmark = pytest.mark.timeout(180)

ROBOTS = 2
WAIT = 10.0  # bound of every wait for something that must arrive


class Inbox:
    """Collects (key, payload) of every sample a raw subscriber gets; waits are bounded."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        with self.cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cv.notify_all()

    def wait_for(self, pred: Callable[[list[tuple[str, bytes]]], bool], timeout: float = WAIT) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: pred(self.items), timeout)

    def keys(self) -> set[str]:
        with self.cv:
            return {k for k, _ in self.items}

    def payloads(self, key: str) -> list[bytes]:
        with self.cv:
            return [p for k, p in self.items if k == key]


class SecureNet:
    def __init__(self, run: str, cred: Path, ep: str):
        self.run = run
        self.cred = cred
        self.ep = ep
        self.buses: list[Bus] = []

    def bus(self, role: str, node_id: int | str = 0, cfg_file: str | None = "auto", inc: int = 1,
            mode: str = "client", timeout_ms: int = 5000) -> Bus:
        """A session with (role, id)'s credentials (``cfg_file=None``: none at all)."""
        zc = self.cred / f"{username(role, str(node_id))}.json5" if cfg_file == "auto" else cfg_file
        b = Bus(BusConfig(self.run, connect=[self.ep], mode=mode, zenoh_config=zc, connect_timeout_ms=timeout_ms),
                role=role, node_id=node_id, incarnation=inc)
        self.buses.append(b)
        return b

    def k(self, rel: str) -> str:
        return f"{keys.prefix(self.run)}/{rel}"


def _port_open(ep: str) -> bool:
    host, _, port = ep.split("/", 1)[1].rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.2):
            return True
    except OSError:
        return False


@contextlib.contextmanager
def secure_router(tmp: Path, robots: int = ROBOTS) -> Iterator[SecureNet]:
    run = run_id("sec")
    cred = make_credentials(tmp / "secure", run, robots)
    with Children() as kids:
        for _ in range(3):  # a port taken between free_endpoint() and bind: try another
            ep = free_endpoint()
            p = kids.spawn(["-m", "runtime.router", "--listen", ep, "--zenoh-config", str(cred / ROUTER_FILE)])
            if wait_until(lambda p=p, ep=ep: p.poll() is not None or _port_open(ep), timeout=20.0) \
                    and p.poll() is None:
                break
        else:
            raise RuntimeError(f"the secure router did not start: {kids.stderr(p)}")
        net = SecureNet(run, cred, ep)
        try:
            yield net
        finally:
            for b in net.buses:
                b.close()
            assert p.poll() is None, f"the router died: {kids.stderr(p)}"


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureNet]:
    with secure_router(tmp_path_factory.mktemp("secure")) as n:
        yield n


def handshake(sender: Bus, key: str, inbox: Inbox, payload: bytes) -> None:
    """Put ``payload`` on ``key`` until ``inbox`` has it: the route sender → router → observer is up."""
    ok = wait_until(lambda: (sender.session.put(key, payload), payload in inbox.payloads(key))[1],
                    timeout=WAIT, interval=0.05)
    assert ok, f"{key}: an allowed put never arrived; got {sorted(inbox.keys())}"


# ---------------------------------------------------------------- the files


def test_files_are_private_and_every_password_distinct(tmp_path: Path) -> None:
    run = run_id("files")
    d = make_credentials(tmp_path / "sec", run, 3)
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    names = {p.name for p in d.iterdir()}
    users = [username(r, i) for r, i in subjects(3)]
    assert names == {f"{u}.json5" for u in users} | {DICTIONARY, ROUTER_FILE}
    for p in d.iterdir():
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600, p
    passwords = {}
    for u in users:
        cfg = json.loads((d / f"{u}.json5").read_text())["transport"]["auth"]["usrpwd"]
        assert cfg["user"] == u and len(cfg["password"]) >= 24
        passwords[u] = cfg["password"]
        zenoh.Config.from_file(str(d / f"{u}.json5"))  # zenoh accepts the file
    assert len(set(passwords.values())) == len(users)
    lines = (d / DICTIONARY).read_text().splitlines()
    assert sorted(lines) == sorted(f"{u}:{pw}" for u, pw in passwords.items())
    router = json.loads((d / ROUTER_FILE).read_text())
    assert router["access_control"]["enabled"] is True
    assert router["access_control"]["default_permission"] == "deny"
    assert not any(pw in (d / ROUTER_FILE).read_text() for pw in passwords.values())
    zenoh.Config.from_file(str(d / ROUTER_FILE))  # zenoh accepts the policy's schema
    again = make_credentials(tmp_path / "sec", run, 3)  # a second run replaces every password
    new = json.loads((again / "agent-0.json5").read_text())["transport"]["auth"]["usrpwd"]["password"]
    assert new != passwords["agent-0"]


def test_credentials_refuse_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        make_credentials(tmp_path / "a", "bad/run", 2)
    with pytest.raises(ValueError):
        make_credentials(tmp_path / "b", "ok", 0)


# ---------------------------------------------------------------- (a) a stranger cannot connect


def test_a_session_without_credentials_cannot_open(net: SecureNet) -> None:
    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=None, timeout_ms=1500)


def test_a_wrong_password_cannot_open(net: SecureNet, tmp_path: Path) -> None:
    cfg = json.loads((net.cred / "agent-0.json5").read_text())
    cfg["transport"]["auth"]["usrpwd"]["password"] = json.loads(
        (net.cred / "agent-1.json5").read_text())["transport"]["auth"]["usrpwd"]["password"]
    bad = tmp_path / "swapped.json5"
    bad.write_text(json.dumps(cfg))
    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=str(bad), timeout_ms=1500)


def test_a_stranger_peer_opens_alone_and_gets_nothing(net: SecureNet) -> None:
    """A peer session opens without a router; with no credentials it never joins the run."""
    world = net.bus("world")
    watcher = net.bus("launch")
    seen = Inbox()
    watcher.session.declare_subscriber(net.k("world/tick"), seen)
    stranger = net.bus("agent", 0, cfg_file=None, mode="peer", timeout_ms=1500)
    got = Inbox()
    stranger.session.declare_subscriber(net.k("**"), got)
    handshake(world, net.k("world/tick"), seen, Tick(k=1, t=0.1, robots_live=[0]).encode())
    assert list(stranger.session.info.routers_zid()) == [] and list(stranger.session.info.peers_zid()) == []
    assert got.items == []


# ---------------------------------------------------------------- (b) a robot cannot drive another


def test_agent_cannot_put_another_robots_cmd(net: SecureNet) -> None:
    world = net.bus("world")
    a0, a1 = net.bus("agent", 0), net.bus("agent", 1)
    cmds: list[Command] = []
    world.subscribe(keys.cmd(net.run, "*"), Command, lambda k, m: cmds.append(m))
    inbox = Inbox()
    world.session.declare_subscriber(keys.cmd(net.run, "*"), inbox)
    handshake(a0, keys.cmd(net.run, 0), inbox, Command(k=0, robot=0, incarnation=1, v=0.0, w=0.0).encode())
    a0.put(keys.cmd(net.run, 1), Command(k=5, robot=1, incarnation=99, v=1.0, w=1.0))  # forged
    a0.put(keys.cmd(net.run, 0), Command(k=6, robot=0, incarnation=1, v=0.5, w=0.0))  # marker
    assert wait_until(lambda: any(c.k == 6 for c in cmds), WAIT)
    assert keys.cmd(net.run, 1) not in inbox.keys()
    assert not any(c.robot == 1 for c in cmds)
    handshake(a1, keys.cmd(net.run, 1), inbox, Command(k=7, robot=1, incarnation=1, v=0.2, w=0.0).encode())
    assert [c.incarnation for c in cmds if c.robot == 1] == [1]  # agent 1's own, never the forged one


# ---------------------------------------------------------------- (c) who may put what

PLAN = Plan(k=1, version=1, incarnation=1, assignments={0: [1]}, targets=[], obstacles_version=0,
            robot_modes={0: "explore"}, classified=0, goal=6)
MESSAGES: dict[str, bytes] = {
    "world/tick": Tick(k=1, t=0.1, robots_live=[0, 1]).encode(),
    "robot/0/obs": b"obs-0", "robot/1/obs": b"obs-1",
    "robot/0/cmd": Command(k=1, robot=0, incarnation=1, v=0.1, w=0.0).encode(),
    "robot/1/cmd": Command(k=1, robot=1, incarnation=1, v=0.1, w=0.0).encode(),
    "robot/0/report": b"report-0", "robot/1/report": b"report-1",
    "coord/plan": PLAN.encode(), "coord/map": KnownMap(version=1, obstacles=[]).encode(),
    "coord/done": Done(k=1, t=0.1, reason="goal", classified=6).encode(),
    "coord/status": Status(k=1, t=0.1, classified=0, goal=6, distance=0.0, measurements_wide=0,
                           measurements_accurate=0, detected=0).encode(),
    "control": Control(cmd="shutdown").encode(),
}
ALLOWED = {  # the issue's table: everything else is refused
    ("world", "0"): {"world/tick", "robot/0/obs", "robot/1/obs"},
    ("coordinator", "0"): {"coord/plan", "coord/map", "coord/done", "coord/status"},
    ("agent", "0"): {"robot/0/cmd", "robot/0/report"},
    ("agent", "1"): {"robot/1/cmd", "robot/1/report"},
    ("launch", "0"): {"control"},
}


@pytest.mark.parametrize("who", sorted(ALLOWED), ids=lambda w: f"{w[0]}-{w[1]}")
def test_put_rights_follow_the_issue(net: SecureNet, who: tuple[str, str]) -> None:
    """Each subject's forbidden puts are dropped; its allowed ones (the markers, sent last) arrive."""
    role, nid = who
    observer = net.bus("coordinator", inc=2)  # may subscribe to everything, like every process
    inbox = Inbox()
    observer.session.declare_subscriber(net.k("**"), inbox)
    sender = net.bus(role, nid, inc=3)
    allowed = sorted(ALLOWED[who])
    handshake(sender, net.k(allowed[0]), inbox, b"probe")
    for rel in sorted(set(MESSAGES) - set(allowed)):
        sender.session.put(net.k(rel), MESSAGES[rel])
    for rel in allowed:
        sender.session.put(net.k(rel), MESSAGES[rel])
    assert inbox.wait_for(lambda items: all((net.k(r), MESSAGES[r]) in items for r in allowed))
    assert inbox.keys() == {net.k(r) for r in allowed}


def test_plans_ticks_and_commands_reach_their_subscribers(net: SecureNet) -> None:
    """The typed path the nodes use: world → tick, coordinator → plan, agent → cmd; agent 0 cannot plan."""
    world, coord, a0 = net.bus("world", inc=4), net.bus("coordinator", inc=4), net.bus("agent", 0, inc=4)
    ticks: list[Tick] = []
    plans: list[Plan] = []
    cmds: list[Command] = []
    a0.subscribe(keys.tick(net.run), Tick, lambda k, m: ticks.append(m))
    a0.subscribe(keys.plan(net.run), Plan, lambda k, m: plans.append(m))
    world.subscribe(keys.cmd(net.run, 0), Command, lambda k, m: cmds.append(m))
    seen = Inbox()
    world.session.declare_subscriber(net.k("coord/**"), seen)
    assert wait_until(lambda: (world.put(keys.tick(net.run), Tick(k=3, t=0.3, robots_live=[0])), ticks)[1], WAIT,
                      interval=0.05)
    assert wait_until(lambda: (coord.put(keys.plan(net.run), PLAN), plans)[1], WAIT, interval=0.05)
    assert plans[0] == Plan.decode(PLAN.encode(), "plan") and ticks[0].k == 3
    n_plans = len(seen.payloads(keys.plan(net.run)))
    a0.put(keys.plan(net.run), Plan(k=9, version=99, incarnation=1, assignments={0: [1, 2, 3]}, targets=[],
                                    obstacles_version=0, robot_modes={}, classified=0, goal=6))  # forged
    a0.put(keys.cmd(net.run, 0), Command(k=9, robot=0, incarnation=4, v=0.0, w=0.0))  # marker, same session
    assert wait_until(lambda: any(c.k == 9 for c in cmds), WAIT)
    coord.put(keys.plan(net.run), PLAN)  # and a genuine one after it, for the world's plan subscriber
    assert seen.wait_for(lambda items: sum(k == keys.plan(net.run) for k, _ in items) > n_plans)
    assert all(Plan.decode(p, "plan").version != 99 for p in seen.payloads(keys.plan(net.run)))
    # (agent 0's own plan subscriber does get its forged plan: zenoh delivers a session's puts to the
    # same session's subscribers locally; the router's policy governs what crosses to other processes)


def test_rogue_credentials_put_nothing(net: SecureNet) -> None:
    """The garbage fault's rogue publisher authenticates but every put it makes is dropped."""
    observer = net.bus("coordinator", inc=5)
    inbox = Inbox()
    observer.session.declare_subscriber(net.k("**"), inbox)
    snapshot: list[set[str]] = []

    def on_query() -> None:
        snapshot.append(inbox.keys())  # what had arrived when the query (sent after the puts) came

    observer.serve(net.k("coord/audit"), on_query)
    # the marker method itself: a put followed by a query from the same session arrives first
    world = net.bus("world", inc=5)
    handshake(world, keys.tick(net.run), inbox, b"tick-probe")
    world.session.put(keys.tick(net.run), b"tick-before-query")
    list(world.session.get(net.k("coord/audit"), timeout=WAIT))
    assert snapshot and keys.tick(net.run) in snapshot[-1] and b"tick-before-query" in inbox.payloads(
        keys.tick(net.run))
    inbox.items.clear()
    snapshot.clear()
    bad = net.bus("rogue", 0, inc=5)
    rng = np.random.default_rng(3)
    targets = [net.k(k) for k in rogue.expand("**", ROBOTS)]
    assert len(targets) >= 10
    for _ in range(5):
        for key in targets:
            bad.put(key, rogue.bad_payload(rng, None), block=False)
    list(bad.session.get(net.k("coord/audit"), timeout=WAIT))
    assert snapshot, "the rogue's query never reached the observer"
    assert snapshot[-1] == set() and inbox.keys() == set()


# ---------------------------------------------------------------- tokens and queryables


def test_liveliness_token_only_for_ones_own_identity(net: SecureNet) -> None:
    world = net.bus("world", inc=6)
    a0 = net.bus("agent", 0, inc=6)
    events: list[tuple[Any, bool]] = []
    world.watch_alive(lambda peer, alive: events.append((peer, alive)))
    forged = a0.session.liveliness().declare_token(keys.alive(net.run, "agent", 1, 777))
    a0.declare_alive()  # marker: alive/agent/0/6
    assert wait_until(lambda: world.newest("agent", 0) is not None and world.newest("agent", 0).incarnation == 6,
                      WAIT)
    assert not any(p.id == "1" and p.incarnation == 777 for p, _ in events)
    a0.withdraw_alive()  # an own token also vanishes through the policy
    assert wait_until(lambda: all(p.incarnation != 6 for p in world.live("agent")), WAIT)
    forged.undeclare()


def test_only_the_owner_answers_its_queryable(net: SecureNet) -> None:
    world = net.bus("world", inc=7)
    a0, a1 = net.bus("agent", 0, inc=7), net.bus("agent", 1, inc=7)
    a0.serve(keys.log(net.run, 1), lambda: b"forged-by-0")  # declaration refused
    a0.serve(keys.log(net.run, 0), lambda: b"log-0")  # marker
    a1.serve(keys.log(net.run, 1), lambda: b"log-1")

    def answers(key: str) -> list[bytes]:
        replies = world.session.get(key, timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE)
        return sorted(r.ok.payload.to_bytes() for r in replies if r.ok is not None)

    assert wait_until(lambda: answers(keys.log(net.run, 0)) == [b"log-0"], WAIT, interval=0.05)
    assert wait_until(lambda: answers(keys.log(net.run, 1)) == [b"log-1"], WAIT, interval=0.05)
    assert answers(keys.log(net.run, 1)) == [b"log-1"]
    # a reply under someone else's key is refused too: agent 0's own queryable answering as robot 1
    own = a0.session.declare_queryable(keys.log(net.run, 0),
                                       lambda q: q.reply(keys.log(net.run, 1), b"forged-reply"))
    assert wait_until(lambda: answers(keys.log(net.run, "*")) == [b"log-0", b"log-1"], WAIT, interval=0.05)
    assert answers(keys.log(net.run, "*")) == [b"log-0", b"log-1"]
    own.undeclare()


def test_only_the_sender_answers_a_repair_request(net: SecureNet) -> None:
    """The ``KEY?k=K`` queryables of gap repair (runtime/repair.py): agent 1 serves its own cmd and
    report, the world the observations; agent 0 posing as robot 1's command, or as the world, is refused."""
    world = net.bus("world", inc=8)
    coord = net.bus("coordinator", inc=8)
    a0, a1 = net.bus("agent", 0, inc=8), net.bus("agent", 1, inc=8)
    keep = [serve(a1, keys.cmd(net.run, 1), lambda _k: Sender(keys.cmd(net.run, 1)), latest=lambda: b"cmd-1"),
            serve(a1, keys.report(net.run, 1), lambda _k: None, latest=lambda: b"report-1"),
            serve(world, keys.obs(net.run, "*"), lambda _k: None, latest=lambda: b"obs"),
            serve(a0, keys.cmd(net.run, 1), lambda _k: None, latest=lambda: b"forged-cmd"),  # refused
            serve(a0, keys.obs(net.run, "*"), lambda _k: None, latest=lambda: b"forged-obs")]  # refused

    def answers(bus: Bus, key: str) -> list[bytes]:
        replies = bus.session.get(key, timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE)
        return sorted(r.ok.payload.to_bytes() for r in replies if r.ok is not None)

    assert wait_until(lambda: answers(world, keys.cmd(net.run, 1)) == [b"cmd-1"], WAIT, interval=0.05)
    assert wait_until(lambda: answers(coord, keys.report(net.run, 1)) == [b"report-1"], WAIT, interval=0.05)
    assert wait_until(lambda: answers(a1, keys.obs(net.run, 1)) == [b"obs"], WAIT, interval=0.05)
    assert answers(world, keys.cmd(net.run, 1)) == [b"cmd-1"]
    assert answers(a1, keys.obs(net.run, 1)) == [b"obs"]
    for q in keep:
        q.undeclare()


# ---------------------------------------------------------------- (d) a whole mission


def _has_nodes() -> bool:
    root = Path(lk.REPO)
    return all((root / pkg / "__main__.py").exists() for pkg in ("world", "agents", "coordinator"))


@pytest.mark.e2e
@pytest.mark.skipif(not _has_nodes(), reason="the world, agents and coordinator node shells are not in the tree yet")
def test_secure_mission_completes(tmp_path: Path) -> None:
    r = lk.run([lk.PAPER, "--secure", "--no-record", "--set", "world.time_limit=300",
                "--fault", "garbage:robot/*/cmd:100"], tmp_path, "secure", timeout=300.0)
    assert r.code == 0, r
    res = r.result
    assert res["completed"] is True and res["classified"] >= res["goal"]
    assert all(p["exit_code"] == 0 for p in res["processes"] if p["role"] != "rogue"), res["processes"]
    sec = r.out / "secure"
    assert {p.name for p in sec.iterdir()} >= {"router-0.json5", "world-0.json5", "launch-0.json5", "rogue-0.json5"}
    assert all(stat.S_IMODE(os.stat(p).st_mode) == 0o600 for p in sec.iterdir())
    logs = {p.name: p.read_text(errors="replace") for p in (r.out / "logs").glob("*.log")}
    sent = re.search(r"rogue: sent (\d+) bad payloads", logs.get("rogue-0.log", ""))
    assert sent and int(sent.group(1)) > 0, logs.get("rogue-0.log", "")[-2000:]  # the fault did run
    # the rogue's garbage never reached the world: nothing was rejected on robot/*/cmd (without --secure the
    # world's log names every rejected payload)
    assert not any("rejected message" in text and "/cmd" in text for name, text in logs.items()
                   if name.startswith("world")), logs.get("world-0.log", "")[-2000:]


def test_command_line_writes_the_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from launch.secure import main

    assert main([str(tmp_path / "c"), "--run", "demo-1", "--robots", "2"]) == 0
    text = capsys.readouterr().out
    for u in ("router-0", "world-0", "coordinator-0", "agent-0", "agent-1", "launch-0"):
        assert str(tmp_path / "c" / f"{u}.json5") in text
        assert (tmp_path / "c" / f"{u}.json5").exists()
    assert main([str(tmp_path / "d"), "--run", "a b", "--robots", "2"]) == 2
    assert not (tmp_path / "d").exists()

"""``--secure``: certificates, mutual TLS, credentials and the router's filters (docs/SECURITY.md).

A router runs as its own process (``python -m hysense.runtime.router``) from the configuration that
``launch.secure.make_credentials`` writes, on a free loopback ``tls/`` port; sessions join it with the
generated per-process files, exactly as the nodes do (``Bus`` with ``--zenoh-config``). The role ×
key × verb table is enumerated in tests/test_policy.py; the insider's mission in tests/test_insider.py.

Refusals are checked without sleeping: a sender's forbidden action is followed by an allowed one (a
marker) on the same session; the observer gets both in order if both pass the router, so once the
marker has arrived a forbidden one that was let through would have arrived before it.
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

import pytest
import zenoh

from hysense.launch import certs
from hysense.launch.secure import DICTIONARY, ROUTER_FILE, make_credentials, subjects, username
from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import Command, Tick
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

    def bus(self, role: str, node_id: int | str = 0, cfg_file: str | Path | None = "auto", inc: int = 1,
            mode: str = "client", timeout_ms: int = 5000, ep: str | None = None) -> Bus:
        """A session with (role, id)'s credentials (``cfg_file=None``: none at all)."""
        zc = self.cred / f"{username(role, str(node_id))}.json5" if cfg_file == "auto" else cfg_file
        b = Bus(BusConfig(self.run, connect=[ep or self.ep], mode=mode, zenoh_config=zc,
                          connect_timeout_ms=timeout_ms), role=role, node_id=node_id, incarnation=inc)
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


def tls(ep: str) -> str:
    return "tls/" + ep.split("/", 1)[1]


@contextlib.contextmanager
def secure_router(tmp: Path, robots: int = ROBOTS, cred: Path | None = None, run: str | None = None
                  ) -> Iterator[SecureNet]:
    run = run or run_id("sec")
    cred = cred or make_credentials(tmp / "secure", run, robots)
    with Children() as kids:
        for _ in range(3):  # a port taken between free_endpoint() and bind: try another
            ep = tls(free_endpoint())
            p = kids.spawn(["-m", "hysense.runtime.router", "--listen", ep, "--zenoh-config", str(cred / ROUTER_FILE)])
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


class Relay:
    """A TCP relay on a free loopback port to ``target`` that keeps every byte it passes (both ways):
    what a capture of the loopback interface would see of those connections."""

    def __init__(self, target: str):
        host, _, port = target.split("/", 1)[1].rpartition(":")
        self.target = (host, int(port))
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.seen = bytearray()
        self.lock = threading.Lock()
        self.socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def endpoint(self, proto: str) -> str:
        return f"{proto}/127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while True:
            try:
                a, _ = self.srv.accept()
            except OSError:
                return
            b = socket.create_connection(self.target)
            self.socks += [a, b]
            for src, dst in ((a, b), (b, a)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            if not data:
                with contextlib.suppress(OSError):
                    dst.shutdown(socket.SHUT_WR)
                return
            with self.lock:
                self.seen += data
            with contextlib.suppress(OSError):
                dst.sendall(data)

    def captured(self) -> bytes:
        with self.lock:
            return bytes(self.seen)

    def close(self) -> None:
        self.srv.close()
        for s in self.socks:
            with contextlib.suppress(OSError):
                s.close()


# ---------------------------------------------------------------- the files


def test_files_are_private_and_every_secret_distinct(tmp_path: Path) -> None:
    run = run_id("files")
    d = make_credentials(tmp_path / "sec", run, 3)
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    names = {p.name for p in d.iterdir()}
    users = [username(r, i) for r, i in subjects(3)]
    assert names == ({f"{u}.{ext}" for u in users for ext in ("json5", "pem", "key")}
                     | {DICTIONARY, ROUTER_FILE, "ca.pem", "router-0.pem", "router-0.key"})  # (no ca.key)
    for p in d.iterdir():
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600 and os.stat(p).st_uid == os.getuid(), p
    passwords = {}
    for u in users:
        cfg = json.loads((d / f"{u}.json5").read_text())["transport"]
        assert cfg["auth"]["usrpwd"]["user"] == u and len(cfg["auth"]["usrpwd"]["password"]) >= 24
        assert cfg["link"]["tls"]["enable_mtls"] is True
        assert certs.common_name(Path(cfg["link"]["tls"]["connect_certificate"])) == u  # its identity
        passwords[u] = cfg["auth"]["usrpwd"]["password"]
        zenoh.Config.from_file(str(d / f"{u}.json5"))  # zenoh accepts the file
    assert len(set(passwords.values())) == len(users)
    assert len({(d / f"{u}.key").read_bytes() for u in users}) == len(users)
    lines = (d / DICTIONARY).read_text().splitlines()
    assert sorted(lines) == sorted(f"{u}:{pw}" for u, pw in passwords.items())
    router = json.loads((d / ROUTER_FILE).read_text())
    assert router["access_control"]["enabled"] is True
    assert router["access_control"]["default_permission"] == "deny"
    assert router["low_pass_filter"][0]["messages"] == ["query"] and router["low_pass_filter"][0]["size_limit"] == 0
    assert not any(pw in (d / ROUTER_FILE).read_text() for pw in passwords.values())
    zenoh.Config.from_file(str(d / ROUTER_FILE))  # zenoh accepts the policy's schema
    again = make_credentials(tmp_path / "sec", run, 3)  # a second run replaces every secret
    new = json.loads((again / "agent-0.json5").read_text())["transport"]["auth"]["usrpwd"]["password"]
    assert new != passwords["agent-0"]


def test_credentials_never_write_through_a_link(tmp_path: Path) -> None:
    target = tmp_path / "elsewhere"
    target.write_text("untouched")
    d = tmp_path / "sec"
    d.mkdir(mode=0o755)
    (d / "agent-0.key").symlink_to(target)
    make_credentials(d, run_id("link"), 1)
    assert target.read_text() == "untouched"
    assert not (d / "agent-0.key").is_symlink() and stat.S_IMODE(os.stat(d).st_mode) == 0o700
    (tmp_path / "linked").symlink_to(d)
    with pytest.raises(ValueError, match="link"):
        certs.private_dir(tmp_path / "linked")


def test_credentials_refuse_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        make_credentials(tmp_path / "a", "bad/run", 2)
    with pytest.raises(ValueError):
        make_credentials(tmp_path / "b", "ok", 0)


# ---------------------------------------------------------------- a stranger cannot connect


def _variant(net: SecureNet, tmp: Path, name: str, edit: Callable[[dict], None]) -> Path:
    cfg = json.loads((net.cred / "agent-0.json5").read_text())
    edit(cfg)
    out = tmp / f"{name}.json5"
    out.write_text(json.dumps(cfg))
    return out


def test_a_session_without_credentials_cannot_open(net: SecureNet) -> None:
    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=None, timeout_ms=1500)


def test_a_client_without_a_certificate_is_refused(net: SecureNet, tmp_path: Path) -> None:
    def no_cert(cfg: dict) -> None:
        for k in ("connect_certificate", "connect_private_key"):
            del cfg["transport"]["link"]["tls"][k]

    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=_variant(net, tmp_path, "nocert", no_cert), timeout_ms=1500)
    net.bus("agent", 0, timeout_ms=5000)  # the same client with its certificate opens


def test_a_certificate_of_another_ca_is_refused(net: SecureNet, tmp_path: Path) -> None:
    other = certs.private_dir(tmp_path / "other")
    crt, key = certs.issue(other, certs.make_ca(other, "stranger"), "agent-0")  # the same name, another CA

    def foreign(cfg: dict) -> None:
        cfg["transport"]["link"]["tls"].update(connect_certificate=str(crt), connect_private_key=str(key))

    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=_variant(net, tmp_path, "foreign", foreign), timeout_ms=1500)


def test_a_wrong_password_cannot_open(net: SecureNet, tmp_path: Path) -> None:
    pw = json.loads((net.cred / "agent-1.json5").read_text())["transport"]["auth"]["usrpwd"]["password"]
    bad = _variant(net, tmp_path, "swapped", lambda c: c["transport"]["auth"]["usrpwd"].update(password=pw))
    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, cfg_file=bad, timeout_ms=1500)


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


def test_plain_tcp_to_the_tls_port_is_refused(net: SecureNet) -> None:
    with pytest.raises(zenoh.ZError):
        net.bus("agent", 0, timeout_ms=1500, ep="tcp/" + net.ep.split("/", 1)[1])


def test_another_processes_certificate_gets_nothing(net: SecureNet, tmp_path: Path) -> None:
    """Agent 1's certificate with agent 0's password (or the other way round) opens a link, as TLS
    and usrpwd each pass, but matches no subject of the policy: everything it sends is dropped."""
    world = net.bus("world", inc=11)
    inbox = Inbox()
    world.session.declare_subscriber(keys.cmd(net.run, "*"), inbox)
    one = json.loads((net.cred / "agent-1.json5").read_text())["transport"]["link"]["tls"]
    mixed = _variant(net, tmp_path, "mixed", lambda c: c["transport"]["link"]["tls"].update(
        connect_certificate=one["connect_certificate"], connect_private_key=one["connect_private_key"]))
    impostor = net.bus("agent", 0, cfg_file=mixed, inc=11)
    genuine = net.bus("agent", 0, inc=12)
    handshake(genuine, keys.cmd(net.run, 0), inbox, b"genuine-0")
    for rel in (keys.cmd(net.run, 0), keys.cmd(net.run, 1)):
        impostor.session.put(rel, b"impostor")
    genuine.session.put(keys.cmd(net.run, 0), b"marker")  # (another session: bounded by its own wait)
    assert inbox.wait_for(lambda items: (keys.cmd(net.run, 0), b"marker") in items)
    got = Inbox()
    impostor.session.declare_subscriber(net.k("**"), got)
    mark = Inbox()
    world.session.declare_subscriber(keys.tick(net.run), mark)
    listener = net.bus("coordinator", inc=11)
    seen = Inbox()
    listener.session.declare_subscriber(keys.tick(net.run), seen)
    handshake(world, keys.tick(net.run), seen, b"tick-after")
    assert b"impostor" not in inbox.payloads(keys.cmd(net.run, 0)) + inbox.payloads(keys.cmd(net.run, 1))
    assert got.items == []


def test_a_query_with_a_payload_is_dropped_at_the_router(net: SecureNet) -> None:
    """A query is a read: the router's filter drops a query that carries data (the nodes would ignore
    it too); the same query without data is answered."""
    coord = net.bus("coordinator", inc=13)
    launcher = net.bus("launch", inc=13)
    asked: list[int] = []
    coord.serve(keys.coord_state(net.run), lambda: (asked.append(1), b"state")[1])

    def answers(payload: bytes | None) -> list[bytes]:
        rs = launcher.session.get(keys.coord_state(net.run), payload=payload, timeout=2.0)
        return [r.ok.payload.to_bytes() for r in rs if r.ok is not None]

    assert wait_until(lambda: answers(None) == [b"state"], WAIT, interval=0.05)
    n = len(asked)
    assert answers(Command(k=1, robot=0, incarnation=1, v=9.0, w=0.0).encode()) == []
    assert answers(None) == [b"state"] and len(asked) == n + 1  # the forged one never reached it
    assert coord.rejected == {}


# ---------------------------------------------------------------- what the wire carries


def _exchange(world: Bus, agent: Bus, marker: bytes) -> None:
    inbox = Inbox()
    world.session.declare_subscriber(keys.cmd(world.run, 0), inbox)
    handshake(agent, keys.cmd(world.run, 0), inbox, marker)
    agent.put(keys.cmd(world.run, 0), Command(k=1, robot=0, incarnation=1, v=0.25, w=0.0))
    assert inbox.wait_for(lambda items: len(items) >= 2)


def test_the_wire_of_a_secure_run_carries_no_plaintext(net: SecureNet) -> None:
    """Every byte between two processes and the router, through a relay on loopback: neither the run id
    (in every key) nor a known payload appears; the same exchange over plain TCP shows both (the check
    can fail)."""
    relay = Relay(net.ep)
    try:
        world = net.bus("world", inc=14, ep=relay.endpoint("tls"))
        agent = net.bus("agent", 0, inc=14, ep=relay.endpoint("tls"))
        _exchange(world, agent, b"known-plaintext-" + net.run.encode())
        wire = relay.captured()
    finally:
        relay.close()
    assert len(wire) > 2000  # the handshake, declarations and messages went through it
    assert net.run.encode() not in wire and b"known-plaintext" not in wire
    with Children() as kids:
        ep = free_endpoint()
        p = kids.spawn(["-m", "hysense.runtime.router", "--listen", ep])
        assert wait_until(lambda: p.poll() is not None or _port_open(ep), timeout=20.0) and p.poll() is None
        open_relay = Relay(ep)
        try:
            run = run_id("plain")
            buses = [Bus(BusConfig(run, connect=[open_relay.endpoint("tcp")]), role=r, node_id=0, incarnation=1)
                     for r in ("world", "agent")]
            try:
                _exchange(buses[0], buses[1], b"known-plaintext-" + run.encode())
            finally:
                for b in buses:
                    b.close()
            plain = open_relay.captured()
        finally:
            open_relay.close()
    assert run.encode() in plain and b"known-plaintext" in plain


# ---------------------------------------------------------------- a whole mission


@pytest.mark.e2e
def test_secure_mission_completes(tmp_path: Path) -> None:
    r = lk.run([lk.PAPER, "--secure", "--no-record", "--set", "world.time_limit=300",
                "--fault", "garbage:robot/*/cmd:100"], tmp_path, "secure", timeout=300.0)
    assert r.code == 0, r
    res = r.result
    assert res["completed"] is True and res["classified"] >= res["goal"]
    assert all(p["exit_code"] == 0 for p in res["processes"] if p["role"] != "rogue"), res["processes"]
    sec = r.out / "secure"
    assert {p.name for p in sec.iterdir()} >= {"router-0.json5", "world-0.json5", "launch-0.json5", "rogue-0.json5",
                                               "ca.pem", "world-0.pem", "world-0.key"}
    assert all(stat.S_IMODE(os.stat(p).st_mode) == 0o600 for p in sec.iterdir())
    logs = {p.name: p.read_text(errors="replace") for p in (r.out / "logs").glob("*.log")}
    sent = re.search(r"rogue: sent (\d+) bad payloads", logs.get("rogue-0.log", ""))
    assert sent and int(sent.group(1)) > 0, logs.get("rogue-0.log", "")[-2000:]  # the fault did run
    # the rogue's garbage never reached the world: nothing was rejected on robot/*/cmd
    assert not any("rejected message" in text and "/cmd" in text for name, text in logs.items()
                   if name.startswith("world")), logs.get("world-0.log", "")[-2000:]


def test_command_line_writes_the_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hysense.launch.secure import main

    assert main([str(tmp_path / "c"), "--run", "demo-1", "--robots", "2", "--router-name", "192.0.2.10"]) == 0
    text = capsys.readouterr().out
    for u in ("router-0", "world-0", "coordinator-0", "agent-0", "agent-1", "launch-0"):
        assert str(tmp_path / "c" / f"{u}.json5") in text
        assert (tmp_path / "c" / f"{u}.json5").exists()
    from cryptography import x509

    alt = x509.load_pem_x509_certificate((tmp_path / "c" / "router-0.pem").read_bytes()).extensions \
        .get_extension_for_class(x509.SubjectAlternativeName).value
    assert "192.0.2.10" in [str(a) for a in alt.get_values_for_type(x509.IPAddress)]
    assert main([str(tmp_path / "d"), "--run", "a b", "--robots", "2"]) == 2
    assert not (tmp_path / "d").exists()


def test_a_secure_run_listens_with_tls_only(tmp_path: Path) -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hysense.launch", "run", lk.PAPER, "--secure", "--listen",
                        "tcp/127.0.0.1:7447",
                        "--out", str(tmp_path / "out")], cwd=lk.REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "expected tls/HOST:PORT" in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
        r.stderr
    assert not (tmp_path / "out").exists()

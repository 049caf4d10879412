"""Routers meshed with ``--connect`` (issue 19, item 3), on loopback: two router processes, a client
of each; Zenoh's own routing carries the run between them, and with the credentials of
``launch.secure_mesh`` each router's access control holds across the mesh.

Refusals are checked as in tests/test_secure.py: a forbidden put is followed by an allowed marker on
the same session, so once the marker has crossed the mesh a forbidden put let through would have too.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from hysense.launch.secure_mesh import ROUTER_CONFIG, make_mesh_credentials, router_user
from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import Command
from hysense.runtime.zconfig import start_router
from tests.helpers import Children, free_endpoint, run_id, wait_until
from tests.test_secure import WAIT, Inbox, _port_open, handshake

pytestmark = pytest.mark.timeout(120)

HOSTS = {"base": [("world", "0"), ("coordinator", "0"), ("launch", "0"), ("rogue", "0")],
         "robots": [("agent", "0"), ("agent", "1")]}


@contextlib.contextmanager
def mesh(tmp: Path, secure: bool) -> Iterator[tuple[str, str, str, Path | None]]:
    """Router A ("base") and router B ("robots", connecting to A). Yields (run, A's ep, B's ep, creds)."""
    run = run_id("mesh")
    cred = make_mesh_credentials(tmp / "cred", run, 2, HOSTS) if secure else None
    with Children() as kids:
        eps: dict[str, str] = {}
        for host, connect in (("base", []), ("robots", ["base"])):
            ep = free_endpoint() if cred is None else "tls/" + free_endpoint().split("/", 1)[1]
            args = ["-m", "hysense.runtime.router", "--listen", ep, *[x for h in connect for x in ("--connect",
                                                                                                   eps[h])]]
            if cred is not None:
                args += ["--zenoh-config", str(cred / host / ROUTER_CONFIG)]
            p = kids.spawn(args)
            assert wait_until(lambda p=p, ep=ep: p.poll() is not None or _port_open(ep), 20.0) and p.poll() is None, \
                kids.stderr(p)
            eps[host] = ep
        yield run, eps["base"], eps["robots"], cred


def _bus(run: str, ep: str, role: str, nid: str, cred: Path | None, host: str, buses: list[Bus]) -> Bus:
    zc = None if cred is None else cred / host / f"{role}-{nid}.json5"
    b = Bus(BusConfig(run, connect=[ep], zenoh_config=zc, connect_timeout_ms=5000), role, nid, incarnation=1)
    buses.append(b)
    return b


@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_clients_of_two_meshed_routers_see_each_other(tmp_path: Path, secure: bool) -> None:
    buses: list[Bus] = []
    with mesh(tmp_path, secure) as (run, ep_a, ep_b, cred):
        try:
            world = _bus(run, ep_a, "world", "0", cred, "base", buses)
            agent = _bus(run, ep_b, "agent", "1", cred, "robots", buses)
            to_world, to_agent = Inbox(), Inbox()
            world.session.declare_subscriber(keys.cmd(run, "*"), to_world)
            agent.session.declare_subscriber(keys.obs(run, 1), to_agent)
            # both directions: B's client to A's, A's client to B's
            handshake(agent, keys.cmd(run, 1), to_world, Command(k=0, robot=1, incarnation=1, v=0.0, w=0.0).encode())
            handshake(world, keys.obs(run, 1), to_agent, b"observation-1")
            # liveliness tokens cross the mesh too (the world counts agents by them)
            seen: list[tuple[str, str, bool]] = []
            world.watch_alive(lambda p, up: seen.append((p.role, p.id, up)))
            agent.declare_alive()
            assert wait_until(lambda: ("agent", "1", True) in seen, WAIT), seen
        finally:
            for b in buses:
                b.close()


def test_access_control_holds_across_the_mesh(tmp_path: Path) -> None:
    """Agent 1's credentials on the robots' host cannot put robot 0's commands, pose as agent 0 or as
    the world; the base's router refuses of the robots' router what no process of that host may do."""
    buses: list[Bus] = []
    with mesh(tmp_path, secure=True) as (run, ep_a, ep_b, cred):
        assert cred is not None
        try:
            world = _bus(run, ep_a, "world", "0", cred, "base", buses)
            coord = _bus(run, ep_a, "coordinator", "0", cred, "base", buses)
            a1 = _bus(run, ep_b, "agent", "1", cred, "robots", buses)
            inbox = Inbox()  # what the base's processes may read of what the robots' host sends
            for bus, rel in ((world, "robot/*/cmd"), (world, "control"), (coord, "robot/*/report"),
                             (coord, "world/tick")):
                bus.session.declare_subscriber(f"{keys.prefix(run)}/{rel}", inbox)
            seen: list[tuple[str, str, int]] = []
            world.watch_alive(lambda p, up: seen.append((p.role, p.id, p.incarnation)) if up else None)
            marker = Command(k=0, robot=1, incarnation=1, v=0.0, w=0.0).encode()
            handshake(a1, keys.cmd(run, 1), inbox, marker)
            for forged in (keys.cmd(run, 0), keys.report(run, 0), keys.tick(run), keys.plan(run), keys.control(run)):
                a1.session.put(forged, b"forged")
            a1.session.liveliness().declare_token(keys.alive(run, "agent", 0, 77))  # posing as agent 0
            a1.declare_alive()  # its own token: allowed
            handshake(a1, keys.cmd(run, 1), inbox, Command(k=1, robot=1, incarnation=1, v=0.0, w=0.0).encode())
            handshake(a1, keys.report(run, 1), inbox, b"report-1")  # (after the forged puts, on another key)
            assert wait_until(lambda: ("agent", "1", 1) in seen, WAIT), seen
            assert inbox.keys() == {keys.cmd(run, 1), keys.report(run, 1)}, sorted(inbox.keys())
            assert ("agent", "0", 77) not in seen
        finally:
            for b in buses:
                b.close()


def test_mesh_credentials_split_the_secrets_by_host(tmp_path: Path) -> None:
    cred = make_mesh_credentials(tmp_path / "c", run_id("m"), 2, HOSTS)
    base, robots = (set(p.name for p in (cred / h).iterdir()) for h in ("base", "robots"))
    assert robots == {f"{u}.{x}" for u in ("agent-0", "agent-1", "router-robots") for x in ("pem", "key")} | \
        {"agent-0.json5", "agent-1.json5", "router.json5", "usrpwd.txt", "ca.pem"}
    assert {"world-0.json5", "coordinator-0.json5", "launch-0.json5", "router.json5", "usrpwd.txt", "ca.pem",
            "router-base.pem", "router-base.key", "world-0.key"} <= base
    assert "ca.key" not in base | robots and not (cred / "ca.key").exists()  # signed, then deleted
    # a router's dictionary holds its own processes and the other routers, nobody else
    users = {ln.split(":")[0] for ln in (cred / "robots" / "usrpwd.txt").read_text().splitlines()}
    assert users == {"agent-0", "agent-1", router_user("base")}
    with pytest.raises(ValueError, match="expected each of"):
        make_mesh_credentials(tmp_path / "d", run_id("m"), 3, HOSTS)  # agent 2 is on no host


def test_a_secure_router_refuses_an_open_neighbour(tmp_path: Path) -> None:
    """A fleet is secure or open as a whole: an open router cannot join a secure one (its tcp/ link to
    the tls/ port never opens), nor a secure router an open one (it opens TLS links only). Each is also
    told to mesh with a router of its own mode, and that link is up before the other is looked at."""
    run = run_id("mode")
    cred = make_mesh_credentials(tmp_path / "cred", run, 2, HOSTS)
    tls_ep = lambda: "tls/" + free_endpoint().split("/", 1)[1]  # noqa: E731
    routers: list[zenoh.Session] = []
    try:
        s_base = tls_ep()
        routers.append(start_router(s_base, zenoh_config=cred / "base" / ROUTER_CONFIG))
        o_base = free_endpoint()
        routers.append(start_router(o_base))
        # an open router dialling the secure one (plain tcp to its port) and an open one
        o_dial = start_router(free_endpoint(), connect=["tcp/" + s_base.split("/", 1)[1], o_base])
        # a secure router dialling the open one and the secure one
        s_dial = start_router(tls_ep(), zenoh_config=cred / "robots" / ROUTER_CONFIG, connect=[o_base, s_base])
        routers += [o_dial, s_dial]
        s_zid, o_zid = str(routers[0].info.zid()), str(routers[1].info.zid())
        assert wait_until(lambda: o_zid in map(str, o_dial.info.routers_zid()), WAIT)
        assert wait_until(lambda: s_zid in map(str, s_dial.info.routers_zid()), WAIT)
        assert s_zid not in map(str, o_dial.info.routers_zid())
        assert o_zid not in map(str, s_dial.info.routers_zid())
    finally:
        for r in routers:
            r.close()

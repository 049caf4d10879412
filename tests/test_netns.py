"""Across machines (issue 8, item 6): two network namespaces joined by a veth pair, the link cut for 2 s.

Namespace A ("the base station") runs the router, the world, the coordinator and a launcher-like
driver (this module's ``drive()``, run as ``python -m tests.test_netns --drive …``); namespace B ("the
robots' host") runs the agents, which reach the router across the veth pair at 10.231.0.1. Both
namespaces and both veth ends are made here and deleted afterwards; the two addresses exist only in
them, and no process is told any other address (A's own processes use A's loopback).

The run uses ``--secure`` credentials (launch.secure): mutual TLS and the policy, as docs/SECURITY.md asks
for multi-host use.
The driver holds no launcher token and the nodes run without ``--launcher-token``: every node stops
as soon as a launcher token it has seen vanishes (runtime/node.py), and from the robots' side a cut
link looks exactly like that, so with a token the agents would end themselves one lease (1 s) into
the cut. The driver ends the run with ``Control(shutdown)`` instead; the test reaps everything.

The run is in realtime mode (``--realtime 4``), as a fleet on real hosts runs: in lockstep a world
whose agents have all vanished steps as fast as it can, so a 2 s cut turns into hundreds of seconds
of sim time with the robots parked, and the coordinator, which never skips a lockstep step, then
waits a step timeout for each of those steps once the agents are back (reported to the lead).

Skipped, with the reason, when the test is not root or ``ip netns``/veth cannot be made.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import PYTHON, REPO, Children, child_env, run_id, wait_until

pytestmark = [pytest.mark.timeout(420), pytest.mark.e2e]

ADDR_A, ADDR_B, PREFIX = "10.231.0.1", "10.231.0.2", 30  # only inside the namespaces made here
PORT = 7447  # a fresh namespace: nothing else listens there
ROBOTS = 3
CUT_AT = 3.0  # s of sim time before the link is cut
CUT_FOR = 2.0  # s of wall time the link stays down (the fault, not a measurement)
REALTIME = 4.0  # the world paces ticks at 4 × wall clock (see the module docstring)
PAPER = str(REPO / "scenarios" / "paper.toml")


# ---------------------------------------------------------------- namespaces


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=15, check=check)


class Netns:
    """Two namespaces A and B, a veth pair between them with ADDR_A/ADDR_B; removed on exit."""

    def __init__(self) -> None:
        tag = secrets.token_hex(3)
        self.a, self.b = f"hsA{tag}", f"hsB{tag}"
        self.veth_a, self.veth_b = f"hva{tag}", f"hvb{tag}"
        self.made: list[str] = []

    def create(self) -> None:
        for ns in (self.a, self.b):
            _ip("netns", "add", ns)
            self.made.append(ns)
        _ip("link", "add", self.veth_a, "netns", self.a, "type", "veth", "peer", "name", self.veth_b, "netns", self.b)
        for ns, dev, addr in ((self.a, self.veth_a, ADDR_A), (self.b, self.veth_b, ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/{PREFIX}", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def link(self, up: bool) -> None:
        _ip("-n", self.b, "link", "set", self.veth_b, "up" if up else "down")

    def exec(self, ns: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]

    def delete(self) -> None:
        for ns in reversed(self.made):
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:  # only processes inside a namespace this test made
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), 9)
            _ip("netns", "del", ns, check=False)  # deleting a namespace destroys its veth end too
        self.made.clear()


@contextlib.contextmanager
def namespaces() -> Iterator[Netns]:
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces and a veth pair")
    if shutil.which("ip") is None:
        pytest.skip("the ip command (iproute2) is not installed")
    ns = Netns()
    try:
        try:
            ns.create()
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot make network namespaces here: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
        yield ns
    finally:
        ns.delete()


class Lines:
    """Reads a child's stdout on a thread; JSON lines are parsed (other lines kept as text)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.items: list[Any] = []
        self.cv = threading.Condition()
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode(errors="replace").strip()
            try:
                item: Any = json.loads(line)
            except ValueError:
                item = line
            with self.cv:
                self.items.append(item)
                self.cv.notify_all()

    def wait(self, pred: Any, timeout: float) -> Any:
        """The first item satisfying ``pred``, waiting up to ``timeout`` s; None if none came."""
        with self.cv:
            found: list[Any] = []

            def check() -> bool:
                found[:] = [x for x in self.items if pred(x)][:1]
                return bool(found)

            self.cv.wait_for(check, timeout)
            return found[0] if found else None

    def of(self, kind: str) -> list[dict[str, Any]]:
        with self.cv:
            return [x for x in self.items if isinstance(x, dict) and kind in x]


# ---------------------------------------------------------------- the driver (runs inside namespace A)


def drive(argv: Sequence[str]) -> int:
    """A launcher without children and without a token: follow ticks, wait for Done, collect, shut down.

    Prints JSON lines: {"tick": k, "t": t}, {"alive": [role, id, inc, bool]}, then {"result": {...}}.
    """
    ap = argparse.ArgumentParser(prog="python -m tests.test_netns --drive")
    ap.add_argument("--run", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--zenoh-config")
    ap.add_argument("--robots", type=int, required=True)
    ap.add_argument("--timeout", type=float, required=True)
    a = ap.parse_args(argv)
    from hysense.runtime import keys
    from hysense.runtime.bus import Bus, BusConfig
    from hysense.runtime.messages import AgentLog, Control, CoordState, Done, Tick, Truth

    out_lock = threading.Lock()

    def emit(obj: dict[str, Any]) -> None:
        with out_lock:
            sys.stdout.write(json.dumps(obj) + "\n")
            sys.stdout.flush()

    state: dict[str, Any] = {"k": -1, "t": 0.0, "done": None}
    bus = Bus(BusConfig(a.run, connect=[a.connect], zenoh_config=a.zenoh_config, connect_timeout_ms=20_000),
              role="launch", node_id="0", incarnation=time.time_ns() // 1000)
    try:
        bus.watch_alive(lambda p, alive: emit({"alive": [p.role, p.id, p.incarnation, alive]}))

        def on_tick(key: str, m: Tick) -> None:
            if m.k > state["k"]:
                state["k"], state["t"] = m.k, m.t

        def on_done(key: str, m: Done) -> None:
            if state["done"] is None:
                state["done"] = {"reason": m.reason, "classified": m.classified, "k": m.k, "t": m.t}

        bus.subscribe(keys.tick(a.run), Tick, on_tick)
        bus.subscribe(keys.done(a.run), Done, on_done)
        end = time.monotonic() + a.timeout
        last = -1
        while state["done"] is None and time.monotonic() < end:
            if state["k"] != last:
                last = state["k"]
                emit({"tick": last, "t": state["t"]})
            time.sleep(0.1)
        result: dict[str, Any] = {"done": state["done"], "k": state["k"]}
        if state["done"] is not None:
            truth = next((r for _ in range(3) for r in bus.query(keys.truth(a.run), Truth, timeout=5.0)), None)
            # the agents' logs first, then the coordinator's state (as the launcher does): what an agent
            # held when asked was reported before, so the coordinator has it by the time it answers
            held: list[list[int]] = []  # [robot, seq, k]
            for i in range(a.robots):
                for lg in bus.query(keys.log(a.run, i), AgentLog, timeout=5.0)[:1]:
                    held.extend([*(int(x) for x in m.id), m.k] for m in lg.measurements)
            coord = next((r for _ in range(3) for r in bus.query(keys.coord_state(a.run), CoordState, timeout=10.0)),
                         None)
            result.update(
                truth_k=truth.k if truth else None,
                distance=sum(r.distance for r in truth.robots) if truth else None,
                true_classes={str(k): v for k, v in truth.classes.items()} if truth else {},
                beliefs={str(k): list(v) for k, v in coord.beliefs.items()} if coord else {},
                classified=list(coord.classified) if coord else None,
                fused=[list(x) for x in coord.fused] if coord else None,
                held=held)
        emit({"result": result})
        bus.put(keys.control(a.run), Control(cmd="shutdown", reason="driver done"))
    finally:
        bus.close()
    return 0 if state["done"] is not None else 1


# ---------------------------------------------------------------- the test


def test_mission_survives_a_two_second_cut_between_hosts(tmp_path: Path) -> None:
    from hysense.launch.score import lost_measurements
    from hysense.launch.secure import make_credentials

    run = run_id("netns")
    cred = make_credentials(tmp_path / "secure", run, ROBOTS, [ADDR_A, "127.0.0.1"])  # (the router's names)
    scen = ["--scenario", PAPER, "--seed", "1", "--set", "world.time_limit=600"]
    common = ["--run", run, *scen, "--no-record", "--log-level", "INFO", "--incarnation", "1",
              "--realtime", str(REALTIME)]
    local_ep, far_ep = f"tls/127.0.0.1:{PORT}", f"tls/{ADDR_A}:{PORT}"
    with namespaces() as ns, Children() as kids:
        env = child_env()
        router = kids.spawn(ns.exec(ns.a, PYTHON, "-m", "hysense.runtime.router", "--listen", f"tls/0.0.0.0:{PORT}",
                                    "--zenoh-config", str(cred / "router-0.json5")), python=False, env=env)
        ready = Lines(router).wait(lambda x: isinstance(x, str) and x.startswith("ready"), 30.0)
        assert ready, f"the router did not start: {kids.stderr(router)}"
        driver = kids.spawn(ns.exec(ns.a, PYTHON, "-m", "tests.test_netns", "--drive", "--run", run,
                                    "--connect", local_ep, "--zenoh-config", str(cred / "launch-0.json5"),
                                    "--robots", str(ROBOTS), "--timeout", "300"), python=False, env=env)
        out = Lines(driver)
        base = {role: kids.spawn(ns.exec(ns.a, PYTHON, "-m", f"hysense.{role}", *common, "--connect", local_ep,
                                         "--zenoh-config", str(cred / f"{role}-0.json5")),
                                 python=False, env=env) for role in ("world", "coordinator")}
        agents = [kids.spawn(ns.exec(ns.b, PYTHON, "-m", "hysense.agents", "--id", str(i), *common, "--connect", far_ep,
                                     "--zenoh-config", str(cred / f"agent-{i}.json5")), python=False, env=env)
                  for i in range(ROBOTS)]
        names = {router.pid: "router", driver.pid: "driver", base["world"].pid: "world",
                 base["coordinator"].pid: "coordinator", **{p.pid: f"agent-{i}" for i, p in enumerate(agents)}}
        everyone = [router, driver, *base.values(), *agents]

        def logs() -> str:
            return "\n".join(f"--- {names[p.pid]} (exit {p.poll()})\n{kids.stderr(p)[-3000:]}" for p in everyone)

        started = out.wait(lambda x: isinstance(x, dict) and x.get("t", 0.0) >= CUT_AT or "result" in x, 180.0)
        assert started and "result" not in started, f"the mission did not get going: {started}\n{logs()}"
        ns.link(up=False)
        try:
            time.sleep(CUT_FOR)
        finally:
            ns.link(up=True)
        got = out.wait(lambda x: isinstance(x, dict) and "result" in x, 300.0)
        assert got is not None, f"no result from the driver\n{logs()}"
        res = got["result"]
        assert res["done"] is not None and res["done"]["reason"] == "goal", f"{res}\n{logs()}"
        assert res["done"]["t"] > started["t"]  # the goal was reached after the cut, not before it
        # the cut was real: every agent's token vanished at the base station and came back, same process
        alive = [tuple(x["alive"]) for x in out.of("alive")]
        for i in range(ROBOTS):
            seq = [up for role, nid, inc, up in alive if role == "agent" and nid == str(i)]
            assert seq[:3] == [True, False, True], f"agent {i}: {seq}\n{logs()}"
            assert {inc for role, nid, inc, _ in alive if role == "agent" and nid == str(i)} == {1}
        # the mission's outcome holds together: the goal is classified and nothing reported was lost
        assert len(res["classified"]) >= 6
        assert res["distance"] > 0 and res["truth_k"] >= res["done"]["k"]
        # (what an agent measured after Done's k is no part of the mission: the coordinator leaves it out)
        held = {(r, seq): k for r, seq, k in res["held"]}
        assert lost_measurements(held, map(tuple, res["fused"]), until=res["truth_k"]) == 0, "measurements lost"
        assert all(p.poll() is None or p.returncode == 0 for p in agents), logs()
        # a clean end across the namespaces: every process exits by itself after the driver's shutdown
        assert wait_until(lambda: all(p.poll() is not None for p in [driver, *base.values(), *agents]), 60.0), \
            logs()
        codes = {names[p.pid]: p.returncode for p in [driver, *base.values(), *agents]}
        assert set(codes.values()) == {0}, f"{codes}\n{logs()}"


if __name__ == "__main__":
    if sys.argv[1:2] == ["--drive"]:
        raise SystemExit(drive(sys.argv[2:]))
    raise SystemExit("usage: python -m tests.test_netns --drive ARGS (the test's driver)")

"""``hysense fleet … --host`` across two network namespaces, a router in each, meshed (issue 19, item 4).

Namespace A ("base") runs its router, the world and the coordinator; namespace B ("robots") runs its
router and the agents; B's router connects to A's across a veth pair. Each side is started by
``hysense fleet FLEET.toml --host NAME``, exactly as on two machines. Once the mission is under way
(an agent has persisted a measurement of tick ≥ 30) the link between the routers is cut for 2 s; the
mission must complete with nothing lost, and both hosts must end cleanly. With ``--secure`` every link
is TLS with mutual authentication, the mission's trajectory hash is an open ``hysense run``'s, a client
without credentials dialling the base's port from the robots' namespace is refused, and a host started
open from the secure fleet file is refused before it starts. Also with ``--secure``, a process
on the robots' host that holds robot 0's credentials and poses as robot 1 (the impostor) is refused:
had its liveliness token or its commands got through, the world would have taken it for robot 1's
newest incarnation and ignored the real agent's commands (``ignored_commands`` would count them).

The run is lockstep: the routers' lease (5 s by default, launch/fleet.py) outlasts the cut, so no
token vanishes and the cut is a stall, not a loss. Skipped where namespaces cannot be made (as
tests/test_netns.py).
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from hysense.launch.result import read_persisted_logs
from tests import launchkit as lk
from tests.helpers import PYTHON, Children, child_env, run_id, wait_until
from tests.test_netns import ADDR_A, PAPER, PORT, namespaces

pytestmark = [pytest.mark.timeout(300), pytest.mark.e2e]

ROBOTS = 2
CUT_K = 30  # the cut starts once a measurement of tick 30 (3 s of sim time) is persisted
CUT_FOR = 2.0  # s of wall time the link stays down
LIMIT = 150.0  # s of wall time for each host


def fleet_file(tmp: Path, run: str, proto: str = "tcp") -> Path:
    p = tmp / "fleet.toml"
    p.write_text(f'''run = "{run}"
scenario = "{PAPER}"
seed = 1
robots = {ROBOTS}
set = ["world.time_limit=300", "world.step_timeout=30"]  # (the 2 s cut a stall, not a held tick)

[hosts.base]
listen = "{proto}/0.0.0.0:{PORT}"
address = "{ADDR_A}"
world = true
coordinator = true

[hosts.robots]
listen = "{proto}/127.0.0.1:{PORT}"
connect = ["base"]
agents = {list(range(ROBOTS))}
''')
    return p


def _newest_k(state: Path) -> int:
    held = read_persisted_logs(state) if state.is_dir() else {}
    return max(held.values(), default=-1)


def _fleet(tmp: Path, secure: bool, record: bool) -> dict:
    """The fleet's run; returns the base's result.json."""
    run = run_id("fleet")
    fleet = fleet_file(tmp, run, "tls" if secure else "tcp")
    env = child_env()
    extra = [] if record else ["--no-record"]
    with namespaces() as ns, Children() as kids:
        if secure:
            made = subprocess.run([PYTHON, "-m", "hysense.launch", "fleet", str(fleet), "--credentials",
                                   str(tmp / "creds")],
                                  env=env, capture_output=True, text=True, timeout=60)
            assert made.returncode == 0, made.stderr
            extra += ["--secure", str(tmp / "creds")]
        out = {h: tmp / f"out-{h}" for h in ("base", "robots")}
        procs = {h: kids.spawn(ns.exec(ns.a if h == "base" else ns.b, PYTHON, "-m", "hysense.launch", "fleet",
                                       str(fleet),
                                       "--host", h, "--out", str(out[h]), "--quiet", "--timeout", str(LIMIT),
                                       *extra), python=False, env=env)
                 for h in ("base", "robots")}
        impostor = None
        if secure:  # robot 0's credentials, posing as robot 1 with a newer incarnation than the real one
            impostor = kids.spawn(ns.exec(ns.b, PYTHON, "-m", "hysense.agents", "--id", "1", "--run", run,
                                          "--scenario", PAPER, "--seed", "1", "--set", f"robots.count={ROBOTS}",
                                          "--set", "world.time_limit=300", "--connect", f"tls/127.0.0.1:{PORT}",
                                          "--zenoh-config", str(tmp / "creds" / "robots" / "agent-0.json5"),
                                          "--incarnation", "99", "--no-record", "--log-level", "INFO"),
                                  python=False, env=env)

        def logs() -> str:
            text = []
            for h, p in procs.items():
                text.append(f"--- fleet --host {h} (exit {p.poll()})\n{kids.stderr(p)[-2000:]}")
                for f in sorted((out[h] / "logs").glob("*.log")) if (out[h] / "logs").is_dir() else []:
                    text.append(f"--- {h}: {f.name}\n{f.read_text(errors='replace')[-1500:]}")
            return "\n".join(text)

        going = wait_until(lambda: _newest_k(out["robots"] / "state") >= CUT_K
                           or any(p.poll() is not None for p in procs.values()), 120.0, 0.05)
        assert going and all(p.poll() is None for p in procs.values()), f"the mission did not get going\n{logs()}"
        cut = time.monotonic()
        ns.link(up=False)
        try:
            ping = subprocess.run(ns.exec(ns.b, "ping", "-c", "1", "-W", "1", ADDR_A), capture_output=True,
                                  timeout=10)
            time.sleep(max(0.0, cut + CUT_FOR - time.monotonic()))
        finally:
            ns.link(up=True)
        assert ping.returncode != 0, "the link was not cut"
        assert procs["base"].poll() is None, f"the mission ended during the cut\n{logs()}"
        assert wait_until(lambda: all(p.poll() is not None for p in procs.values()), LIMIT, 0.1), logs()
        codes = {h: p.returncode for h, p in procs.items()}
        assert codes == {"base": 0, "robots": 0}, f"{codes}\n{logs()}"
        import json

        res = json.loads((out["base"] / "result.json").read_text())
        assert res["completed"] and res["reason"].startswith("goal reached"), res["reason"]
        assert res["lost_measurements"] == 0 and res["collisions"] == 0, res
        assert all(res["invariants"].values()), res["invariants"]
        assert res["fleet"]["host"] == "base"
        assert sorted((p["role"], p["id"]) for p in res["processes"]) == [("coordinator", "0"), ("router", "0"),
                                                                          ("world", "0")]
        assert res["ticks"] > CUT_K and res["distance_per_robot"].keys() == {"0", "1"}
        host = json.loads((out["robots"] / "host.json").read_text())
        assert sorted(p["id"] for p in host["processes"] if p["role"] == "agent") == ["0", "1"]
        assert all(p["exit_code"] == 0 for p in host["processes"]), host
        if record:  # each host renders its own processes' recording
            assert (out["base"] / "run.rrd").stat().st_size > 0 and (out["robots"] / "run.rrd").stat().st_size > 0
        if impostor is not None:
            assert res["ignored_commands"] == 0, "the impostor's token or commands reached the world"
            assert wait_until(lambda: impostor.poll() is not None, 30.0), kids.stderr(impostor)
        if secure:  # the fleet is secure as a whole: an open client, and an open start of a host, are refused
            stranger = subprocess.run(ns.exec(ns.b, PYTHON, "-m", "hysense.launch.rogue", "--insider", "--run", run,
                                              "--connect", f"tcp/{ADDR_A}:{PORT}", "--robots", str(ROBOTS)),
                                      env=env, capture_output=True, text=True, timeout=60)
            assert stranger.returncode != 0 and "Unable to connect" in stranger.stderr, stranger.stderr[-2000:]
            open_host = subprocess.run([PYTHON, "-m", "hysense.launch", "fleet", str(fleet), "--host", "robots"],
                                       env=env,
                                       capture_output=True, text=True, timeout=60)
            assert open_host.returncode == 2 and "is secure in a fleet that is open" in open_host.stderr, \
                open_host.stderr
    return res


def test_fleet_across_two_namespaces_survives_a_two_second_cut(tmp_path: Path) -> None:
    _fleet(tmp_path, secure=False, record=True)


def test_secure_fleet_survives_the_cut_and_refuses_another_robots_credentials(tmp_path: Path) -> None:
    """With TLS on every link and the policy on both routers, the same mission as an open run."""
    res = _fleet(tmp_path, secure=True, record=False)
    plain = lk.run([PAPER, "--robots", str(ROBOTS), "--seed", "1", "--no-record", "--set", "world.time_limit=300",
                    "--set", "world.step_timeout=30"], tmp_path, "plain")
    assert plain.code == 0, plain
    assert res["held_ticks"] == 0, res["held_ticks"]  # (a held tick would be another run than the seed's)
    assert res["trajectory_hash"] == plain.result["trajectory_hash"]
    assert res["ticks"] == plain.result["ticks"] and res["classified"] == plain.result["classified"]

"""``hysense fleet FLEET.toml``: one run across hosts, a router per host, meshed.

A fleet file says which host runs which processes and how the hosts' routers mesh::

    run = "mission-7"                    # the run id, the same on every host
    scenario = "../scenarios/paper.toml" # relative to the fleet file
    seed = 7
    robots = 3                           # optional: robots.count
    set = ["world.time_limit=300"]       # optional: scenario overrides, as hysense run --set
    realtime = 0.0                       # optional: 0 = lockstep (default), X > 0 = X × wall clock
    lease_ms = 5000                      # optional: the routers' lease (see below)

    [hosts.base]
    listen = "tcp/0.0.0.0:7447"          # where its router listens
    address = "192.0.2.10"               # how the other hosts reach it (default: listen's host)
    world = true
    coordinator = true

    [hosts.robots]
    listen = "tcp/127.0.0.1:7447"
    connect = ["base"]                   # routers to mesh with: host names (or endpoints)
    agents = [0, 1, 2]

``hysense fleet FLEET.toml --host NAME`` starts that host's router (``runtime.router --connect`` to its
neighbours: Zenoh's router-to-router routing carries the run, nothing of ours relays) and that host's
processes, each a client of the local router, all with the fleet's run id and the scenario resolved
from the fleet file (every host resolves the same file, seed and overrides to the same scenario: its
digest is printed by ``--check`` and logged by every host). The host that runs the world is the run's
launcher, as ``hysense run`` is (it reuses launch.mission.Mission): it holds the launcher token, follows
the mission, collects, scores and writes ``result.json`` and ``run.rrd`` (its own processes'
recording; every other host renders its own processes' ``run.rrd``), then ends the run with
``Control(shutdown)``. Another host waits until its processes have exited, then stops its router.

``--check`` prints what each host runs and which endpoints must be reachable from where, and refuses
(exit 2, one line) a fleet that places a process twice or nowhere, names an unknown host, or whose
routers do not form one mesh, or a host whose mode (``tls/`` endpoints or not) differs from the fleet's
(``--secure`` or not). ``--credentials DIR`` writes ``DIR/{host}/`` for ``--secure DIR``
(launch/secure_mesh.py); copy each host's directory, and only that one, to that host; ``--check
--secure DIR`` checks each file's mode and owner.

The lease. A router announces ``lease_ms`` (default 5 s); a neighbour declares the link lost after
that long without a word. A cut shorter than the lease is then a stall: TCP delivers what was queued
once the link is back, no liveliness token vanishes and nothing is lost. A longer cut makes the far
side's tokens vanish: the world stops those robots and, like every node, the far processes end when
the launcher token they saw vanishes. The processes keep their own 1 s lease to their local router,
so a dead process is still noticed at once.

Reading the fleet file into a plan and checking it is launch/fleet_plan.py's; this module starts a
host's share of the plan and is the command.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hysense.launch.fleet_plan import (
    Fleet,
    FleetError,
    Host,
    check_credentials,
    check_modes,
    describe,
    load_fleet,
    scenario_digest,
)
from hysense.launch.mission import Mission
from hysense.launch.run import RunOptions, run_mission

log = logging.getLogger("hysense.fleet")


class HostMission(Mission):
    """One host's share of a fleet: its router (meshed with its neighbours) and its processes. On the
    world's host it is the run's launcher, as in ``hysense run``; elsewhere it opens no bus of its own."""

    fleet: Fleet
    host: Host
    creds: Path | None = None

    def _here(self, role: str, node_id: str) -> bool:
        return (role, node_id) in self.host.processes()

    def _credentials(self) -> Path | None:
        """The host's credentials with every path pointing where they are on this host."""
        from hysense.launch.secure_mesh import localize

        return localize(self.creds, self.out / "secure") if self.creds is not None else None

    def _router_listen(self) -> list[str]:
        return [str(self.host.listen)]

    def _router_extra(self) -> list[str]:
        extra = ["--lease-ms", str(self.fleet.lease_ms)]
        for _, ep in self.fleet.neighbours(self.host):
            extra += ["--connect", str(ep)]
        return extra

    def _router_config(self) -> Path:
        from hysense.launch.secure_mesh import ROUTER_CONFIG

        assert self.secure_dir is not None
        return self.secure_dir / ROUTER_CONFIG

    def _open_bus(self) -> None:
        if self.host.world:
            super()._open_bus()


def host_mission(f: Fleet, host: Host, creds: Path | None) -> Callable[[RunOptions], HostMission]:
    def make(opts: RunOptions) -> HostMission:
        m = HostMission(opts)
        m.fleet, m.host, m.creds = f, host, creds
        return m

    return make


def run_share(make: Callable[[RunOptions], HostMission], opts: RunOptions, timeout: float) -> tuple[int, list[dict]]:
    """A host without the world: start its router and processes, wait until the processes have
    exited (the launcher's shutdown, or the launcher token gone), then stop the router."""
    m = make(opts)
    stop = threading.Event()
    prev = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        m.start()
        nodes = [c for c in m.sup.children if c.role != "router"]
        end = time.monotonic() + timeout
        while not stop.is_set() and time.monotonic() < end:
            m.sup.poll()
            if nodes and all(c.gone for c in nodes):  # (a host with a router only runs until stopped)
                break
            time.sleep(0.1)
        else:
            m.stop_reason = "interrupted" if stop.is_set() else f"wall-clock timeout after {timeout:.0f} s"
    finally:
        m.shutdown()
        for s, h in prev.items():
            signal.signal(s, h)
    procs = [c.record() for c in m.sup.children]
    ok = m.stop_reason is None and all(p["exit_code"] == 0 for p in procs if p["role"] != "router")
    summary = {"run_id": opts.run_id, "host": m.host.name, "reason": m.stop_reason or "processes exited",
               "processes": procs, "rrd": str(opts.out / "run.rrd") if (opts.out / "run.rrd").exists() else None}
    (opts.out / "host.json").write_text(json.dumps(summary, indent=1, default=str))
    return (0 if ok else 1), procs


# ---------------------------------------------------------------- the command


def add_parser(sub: Any) -> None:
    p = sub.add_parser("fleet", help="run one mission across hosts from a fleet file (a router per host)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("fleet", metavar="FLEET.toml", help="the fleet file")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--host", metavar="NAME", help="start this host's router and processes")
    what.add_argument("--check", action="store_true", help="print what each host runs and what must be reachable")
    what.add_argument("--credentials", metavar="DIR", type=Path,
                      help="write DIR/{host}/ for --secure DIR (copy each to its host)")
    p.add_argument("--secure", metavar="DIR", type=Path,
                   help="use the credentials in DIR/{host}/ (mutual TLS, a certificate per process, access "
                        "control on every router; every router must listen on tls/)")
    p.add_argument("-o", "--out", metavar="DIR", help="this host's run directory (default runs/RUN-HOST)")
    p.add_argument("--timeout", type=float, metavar="SEC", help="wall-clock limit for this host")
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    p.add_argument("--no-record", action="store_true", help="do not write Rerun recordings")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_fleet)


def cmd_fleet(a: argparse.Namespace) -> int:
    from hysense.launch.cli import UsageError
    from hysense.launch.cli_run import print_outcome

    try:
        f = load_fleet(a.fleet)
        scen = f.scenario()
        if a.credentials is not None:
            from hysense.launch.secure_mesh import make_mesh_credentials

            check_modes(f, secure=True)
            names = {n: [h.listen.host.strip("[]"), *([h.address] if h.address else [])] for n, h in f.hosts.items()}
            out = make_mesh_credentials(a.credentials, f.run, scen.robots.count, f.placement(), names)
            for name in f.hosts:
                print(f"host {name}: copy {out / name}/ to that host (keep its mode) and pass --secure {out}")
            return 0
        check_modes(f, secure=a.secure is not None)
        if a.secure is not None:
            for name in (f.hosts if a.check else [a.host] if a.host in f.hosts else []):
                check_credentials(f, a.secure.resolve(), name)
        if a.check:
            print("\n".join(describe(f, scen, a.secure)))
            return 0
        if a.host not in f.hosts:
            raise FleetError(f"--host {a.host}: expected one of {', '.join(f.hosts)}")
        if a.timeout is not None and a.timeout <= 0:
            raise FleetError(f"--timeout: expected a positive number of seconds, got {a.timeout}")
        from hysense.launch.faults import FaultPlan

        FaultPlan.from_specs(list(scen.faults), scen)
    except ValueError as exc:  # FleetError, ScenarioError, a bad fault
        raise UsageError(str(exc)) from None
    host = f.hosts[a.host]
    out = Path(a.out) if a.out else Path("runs") / f"{f.run}-{host.name}"
    creds = (a.secure.resolve() / host.name) if a.secure is not None else None
    opts = RunOptions(scenario=scen, out=out, run_id=f.run, realtime=f.realtime, timeout=a.timeout,
                      log_level=a.log_level, faults=list(scen.faults), record=not a.no_record,
                      progress=not a.quiet and host.world, secure=creds is not None,
                      router_listen=str(host.listen.local()))
    make = host_mission(f, host, creds)
    print(f"host {host.name}: run {f.run}, scenario sha256 {scenario_digest(scen)}, router on {host.listen}, "
          f"runs {', '.join(f'{r} {i}' for r, i in host.processes()) or 'no process'}", file=sys.stderr)
    if host.world:
        code, result = run_mission(opts, make)
        result["fleet"] = {"host": host.name, "hosts": {n: [f"{r}-{i}" for r, i in procs]
                                                        for n, procs in f.placement().items()}}
        (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
        print_outcome(result, out, code)
        return code
    pace = f.realtime if f.realtime > 0 else 5.0
    limit = a.timeout or max(300.0, 3.0 * scen.world.time_limit / pace + 2 * scen.world.startup_timeout)
    code, procs = run_share(make, opts, limit)
    print(f"host {host.name}: {'done' if code == 0 else 'FAILED'}: "
          + ", ".join(f"{p['role']}-{p['id']} exit {p['exit_code']}" for p in procs))
    print(f"logs:      {out / 'logs'}")
    return code

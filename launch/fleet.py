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
launcher, as ``hysense run`` is (it reuses launch.run.Mission): it holds the launcher token, follows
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
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hysense.launch.run import Mission, RunOptions, run_mission
from hysense.runtime import keys
from hysense.runtime.scenario import Scenario, load_scenario

log = logging.getLogger("hysense.fleet")

TOP_KEYS = {"run", "scenario", "seed", "robots", "set", "realtime", "lease_ms", "hosts"}
HOST_KEYS = {"listen", "address", "connect", "world", "coordinator", "agents"}
PROTOCOLS = ("tcp", "tls", "udp", "quic")
ANY_HOST = ("0.0.0.0", "[::]")


class FleetError(ValueError):
    """A fleet file or a fleet command line that cannot be run (one line: what was expected)."""


@dataclasses.dataclass(frozen=True)
class Endpoint:
    proto: str
    host: str
    port: int

    @classmethod
    def parse(cls, text: str, where: str) -> Endpoint:
        proto, sep, rest = str(text).partition("/")
        host, _, port = rest.rpartition(":")
        v6 = host.startswith("[") and host.endswith("]")
        if not sep or proto not in PROTOCOLS or not host or (":" in host and not v6) or not port.isdigit() \
                or not 0 < int(port) < 65536:
            raise FleetError(f"{where}: {text!r}: expected an endpoint PROTO/HOST:PORT ({'|'.join(PROTOCOLS)})")
        return cls(proto, host, int(port))

    def __str__(self) -> str:
        return f"{self.proto}/{self.host}:{self.port}"

    def local(self) -> Endpoint:
        """Where a process on the same host reaches this listener."""
        if self.host in ANY_HOST:
            return Endpoint(self.proto, "[::1]" if ":" in self.host else "127.0.0.1", self.port)
        return self


@dataclasses.dataclass(frozen=True)
class Host:
    name: str
    listen: Endpoint
    address: str | None
    connect: tuple[str, ...]  # host names or endpoints
    world: bool
    coordinator: bool
    agents: tuple[int, ...]

    def processes(self) -> list[tuple[str, str]]:
        """(role, id) of the nodes it runs, in start order."""
        return [*([("world", "0")] if self.world else []), *([("coordinator", "0")] if self.coordinator else []),
                *[("agent", str(i)) for i in self.agents]]

    def reached_at(self) -> Endpoint:
        """Where the other hosts reach its router."""
        if self.address is not None:
            return Endpoint(self.listen.proto, self.address, self.listen.port)
        if self.listen.host in ANY_HOST:
            raise FleetError(f"hosts.{self.name}.address: expected the address other hosts reach it at "
                             f"(its router listens on {self.listen} and another host connects to it)")
        return self.listen


@dataclasses.dataclass(frozen=True)
class Fleet:
    path: Path
    run: str
    scenario_file: Path
    seed: int | None
    robots: int | None
    overrides: tuple[str, ...]
    realtime: float
    lease_ms: int
    hosts: dict[str, Host]

    @property
    def lead(self) -> Host:
        """The host that runs the world: the run's launcher."""
        return next(h for h in self.hosts.values() if h.world)

    def neighbours(self, host: Host) -> list[tuple[str, Endpoint]]:
        """(name, endpoint) of every router ``host``'s router connects to (name "" for a bare endpoint)."""
        out = []
        for c in host.connect:
            if "/" in c:
                out.append(("", Endpoint.parse(c, f"hosts.{host.name}.connect")))
            else:
                out.append((c, self.hosts[c].reached_at()))
        return out

    def scenario(self) -> Scenario:
        overrides = list(self.overrides) + ([f"robots.count={self.robots}"] if self.robots is not None else [])
        scen = load_scenario(self.scenario_file, seed=self.seed, overrides=overrides)
        self._check_agents(scen.robots.count)
        return scen

    def _check_agents(self, robots: int) -> None:
        placed = sorted(i for h in self.hosts.values() for i in h.agents)
        if placed != list(range(robots)):
            raise FleetError(f"hosts.*.agents: expected each robot id 0..{robots - 1} on exactly one host "
                             f"(the scenario has {robots} robots), got {placed}")

    def placement(self) -> dict[str, list[tuple[str, str]]]:
        """Host → (role, id) of everything that holds credentials there (the launcher and the rogue
        publisher of a garbage fault run where the world does)."""
        out = {name: h.processes() for name, h in self.hosts.items()}
        out[self.lead.name] += [("launch", "0"), ("rogue", "0")]
        return out


def _typed(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str, default: Any) -> Any:
    if key not in table:
        return default
    v = table[key]
    if not isinstance(v, kind) or (kind is not bool and isinstance(v, bool)):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise FleetError(f"{where}{key}: expected {names}, got {v!r}")
    return v


def load_fleet(path: str | Path) -> Fleet:
    """Read and check a fleet file (not the scenario: ``Fleet.scenario()``). FleetError on any problem."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except OSError as exc:
        raise FleetError(f"{p}: cannot read the fleet file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FleetError(f"{p}: not valid TOML ({exc})") from None
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise FleetError(f"{p}: unknown key {sorted(unknown)[0]!r}; expected {', '.join(sorted(TOP_KEYS))}")
    run = _typed(raw, "run", str, "", None)
    if run is None:
        raise FleetError(f"{p}: run: expected the run id every host shares, e.g. run = \"mission-7\"")
    try:
        keys.check_run_id(run)
    except ValueError as exc:
        raise FleetError(f"run: {exc}") from None
    scen = _typed(raw, "scenario", str, "", None)
    if scen is None:
        raise FleetError(f"{p}: scenario: expected a scenario file (.toml or .json), relative to the fleet file")
    robots = _typed(raw, "robots", int, "", None)
    if robots is not None and robots < 1:
        raise FleetError(f"robots: expected a positive number, got {robots}")
    sets = _typed(raw, "set", list, "", [])
    if not all(isinstance(x, str) for x in sets):
        raise FleetError("set: expected a list of \"KEY=VALUE\" strings")
    realtime = float(_typed(raw, "realtime", (int, float), "", 0.0))
    lease = _typed(raw, "lease_ms", int, "", 5000)
    if realtime < 0:
        raise FleetError(f"realtime: expected X > 0 (or 0 for lockstep), got {realtime}")
    if lease < 1000:
        raise FleetError(f"lease_ms: expected at least 1000 ms, got {lease}")
    tables = _typed(raw, "hosts", dict, "", {})
    hosts = {name: _host(name, t) for name, t in tables.items()}
    if not hosts:
        raise FleetError(f"{p}: hosts: expected at least one [hosts.NAME] table")
    fleet = Fleet(p, run, (p.parent / scen), _typed(raw, "seed", int, "", None), robots, tuple(sets), realtime,
                  lease, hosts)
    _check_layout(fleet)
    return fleet


def _host(name: str, t: Any) -> Host:
    where = f"hosts.{name}."
    if not isinstance(t, dict):
        raise FleetError(f"hosts.{name}: expected a table")
    try:
        keys.check_run_id(name)
    except ValueError:
        raise FleetError(f"hosts.{name}: expected a host name of 1-64 characters of [A-Za-z0-9_-]") from None
    unknown = set(t) - HOST_KEYS
    if unknown:
        raise FleetError(f"{where}{sorted(unknown)[0]}: unknown key; expected {', '.join(sorted(HOST_KEYS))}")
    if "listen" not in t:
        raise FleetError(f"{where}listen: expected the endpoint its router listens on, e.g. \"tcp/0.0.0.0:7447\"")
    connect = _typed(t, "connect", list, where, [])
    agents = _typed(t, "agents", list, where, [])
    if not all(isinstance(c, str) for c in connect):
        raise FleetError(f"{where}connect: expected a list of host names or endpoints")
    if not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in agents) \
            or len(set(agents)) != len(agents):
        raise FleetError(f"{where}agents: expected a list of distinct robot ids (0, 1, …)")
    return Host(name, Endpoint.parse(_typed(t, "listen", str, where, ""), f"{where}listen"),
                _typed(t, "address", str, where, None), tuple(connect), _typed(t, "world", bool, where, False),
                _typed(t, "coordinator", bool, where, False), tuple(agents))


def _check_layout(f: Fleet) -> None:
    for role in ("world", "coordinator"):
        on = [h.name for h in f.hosts.values() if getattr(h, role)]
        if len(on) != 1:
            raise FleetError(f"hosts.*.{role}: expected exactly one host with {role} = true, got "
                             f"{', '.join(on) or 'none'}")
    for h in f.hosts.values():
        for c in h.connect:
            if "/" not in c and c not in f.hosts:
                raise FleetError(f"hosts.{h.name}.connect: {c!r}: expected a host of this file "
                                 f"({', '.join(f.hosts)}) or an endpoint")
            if c == h.name:
                raise FleetError(f"hosts.{h.name}.connect: a router does not connect to itself")
        f.neighbours(h)  # every endpoint it names must be reachable: an address is known
    # the routers must form one mesh, or some processes never meet
    seen, todo = set(), [next(iter(f.hosts))]
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        seen.add(n)
        todo += [c for c in f.hosts[n].connect if c in f.hosts]
        todo += [o for o, h in f.hosts.items() if n in h.connect]
    alone = [n for n in f.hosts if n not in seen]
    if alone:
        raise FleetError(f"hosts {', '.join(alone)}: not meshed with {', '.join(sorted(seen))}: expected a "
                         f"connect = [...] that joins them")


def scenario_digest(scen: Scenario) -> str:
    """sha256 of the resolved scenario (what every host must agree on), first 16 hex digits."""
    return hashlib.sha256(json.dumps(scen.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def describe(f: Fleet, scen: Scenario, secure: Path | None = None) -> list[str]:
    """What ``--check`` prints: what each host runs, which endpoints must be reachable from where."""
    mode = f"realtime {f.realtime:g}x" if f.realtime > 0 else "lockstep"
    lines = [f"fleet {f.run}: scenario {scen.name} ({f.scenario_file}), seed {scen.seed}, {scen.robots.count} "
             f"robots, {mode}; resolved scenario sha256 {scenario_digest(scen)}; router lease {f.lease_ms} ms"
             + (f"; --secure {secure}" if secure else "")]
    for h in f.hosts.values():
        procs = ", ".join([*(["world"] if h.world else []), *(["coordinator"] if h.coordinator else []),
                           *([f"agents {', '.join(map(str, h.agents))}"] if h.agents else [])]) or "no process"
        mesh = "; ".join(f"connects to {n or 'router'} at {ep}" for n, ep in f.neighbours(h))
        lead = "; the run's launcher: writes result.json and run.rrd" if h.world else ""
        lines.append(f"host {h.name}: router listens on {h.listen}" + (f", {mesh}" if mesh else "")
                     + f"; runs {procs} (clients of {h.listen.local()}){lead}")
    lines.append("must be reachable:")
    for h in f.hosts.values():
        for n, ep in f.neighbours(h):
            whose = f"{n}'s router" if n else "a router"
            lines.append(f"  {ep} ({whose}) from {h.name}")
        lines.append(f"  {h.listen.local()} (its own router) from every process on {h.name}")
    return lines


def check_modes(f: Fleet, secure: bool) -> None:
    """A fleet is secure or open as a whole: with ``--secure`` every router listens and connects with
    TLS (``tls/``), without it none does. FleetError naming the first host whose mode differs."""
    want = "tls" if secure else "tcp, udp or quic"
    for h in f.hosts.values():
        eps = [("listen", h.listen), *((f"connect ({n or 'endpoint'})", ep) for n, ep in f.neighbours(h))]
        for what, ep in eps:
            if (ep.proto == "tls") != secure:
                mode, fleet = ("open", "secure (--secure)") if secure else ("secure", "open (no --secure)")
                raise FleetError(f"hosts.{h.name}.{what.split()[0]}: {ep} is {mode} in a fleet that is {fleet}: "
                                 f"expected {want} on every host")


def check_credentials(f: Fleet, secure: Path, host: str) -> Path:
    """``secure/{host}`` if it holds every file that host needs, each a regular file of ours with mode
    0600 in a directory of ours with mode 0700, else FleetError."""
    import os
    import stat

    from hysense.launch.certs import CA_CERT
    from hysense.launch.secure import username
    from hysense.launch.secure_mesh import HOST_DICTIONARY, ROUTER_CONFIG, router_user

    d = secure / host
    need = [ROUTER_CONFIG, HOST_DICTIONARY, CA_CERT, f"{router_user(host)}.pem", f"{router_user(host)}.key",
            *[f"{username(r, i)}.{ext}" for r, i in f.placement()[host] for ext in ("json5", "pem", "key")]]
    missing = [n for n in need if not (d / n).is_file()]
    if missing:
        raise FleetError(f"--secure {secure}: {d / missing[0]} is missing; expected the directory that "
                         f"hysense fleet {f.path} --credentials DIR wrote for host {host}")
    for path, mode in [(d, 0o700), *((d / n, 0o600) for n in need)]:
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode):
            raise FleetError(f"--secure {secure}: {path} is a symbolic link; expected the file itself")
        if st.st_uid != os.getuid():
            raise FleetError(f"--secure {secure}: {path} is owned by uid {st.st_uid}; expected ours ({os.getuid()})")
        if stat.S_IMODE(st.st_mode) != mode:
            raise FleetError(f"--secure {secure}: {path} has mode {stat.S_IMODE(st.st_mode):04o}; expected "
                             f"{mode:04o} (chmod {mode:o} it, or write the credentials again)")
    return d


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
    from hysense.launch.cli import UsageError, print_outcome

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

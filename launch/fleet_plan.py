"""The fleet file read into a plan: which host runs which processes, where each router listens and
whom it connects to, and the checks ``hysense fleet --check`` makes before anything starts.

``load_fleet(path)`` reads and validates a fleet file (the format is launch/fleet.py's docstring) into a
frozen :class:`Fleet` of :class:`Host` and :class:`Endpoint` values, raising :class:`FleetError` (one line
naming the key) for a process placed twice or nowhere, an unknown host or routers that do not form one
mesh. ``describe``, ``check_modes`` and ``check_credentials`` are what ``--check`` prints and refuses;
``scenario_digest`` is the hash every host logs. Starting a host's processes is launch/fleet.py's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any

from hysense.runtime import keys
from hysense.runtime.scenario import Scenario, load_scenario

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

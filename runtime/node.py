"""The common node command line and lifecycle (docs/INTERNALS.md "Command line of every node").

A role's process shell subclasses :class:`Node`::

    class WorldNode(Node):
        role = "world"
        needs_truth = True           # the world gets the full scenario; others get Scenario.public()

        def setup(self) -> None:     # subscriptions, queryables (the bus is open, not yet alive)
            self.bus.subscribe(keys.cmd(self.run_id, "*"), Command, self.on_cmd)

        def loop(self) -> None:      # the role's work; return when self.stopping
            while not self.stopping:
                ...

    def main(argv=None) -> int:
        return WorldNode.main(argv)

``Node.run()`` does, in order: logging to stderr with a ``role/id`` prefix, load the scenario, open
the bus, open the recording, subscribe to ``control`` and watch liveliness, ``setup()``, declare the
liveliness token (ready), ``loop()``, then ``teardown()``, close the recording (a capture file; a node started
by hand, without ``--launcher-token``, renders it to ``.rrd`` here, see runtime/recording.py) and
the bus. It stops (``self.stop_event`` set, ``loop`` should return) on ``Control(cmd="shutdown")``,
on SIGTERM/SIGINT, or when the launcher's token ``alive/launch/0/*`` vanishes (once one was seen; with
``--launcher-token`` one is also expected within world.startup_timeout). Exit code 0 on a clean
shutdown, 1 if the loop raised, 2 for a bad scenario or command line, 3 if the bus could not open.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from hysense.runtime import keys, sched, trace
from hysense.runtime.bus import Bus, BusConfig, Peer
from hysense.runtime.faults import FaultSpecError, parse_faults
from hysense.runtime.messages import Control
from hysense.runtime.recording import close_recording, open_recording
from hysense.runtime.scenario import Scenario, ScenarioError, load_scenario
from hysense.runtime.zconfig import endpoints

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_BUS = 0, 1, 2, 3
T = TypeVar("T")


def add_node_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the common node arguments to ``parser`` (``--id`` too, unless the parser already has it)."""
    g = parser.add_argument_group("node")
    if "--id" not in parser._option_string_actions:  # noqa: SLF001 - argparse has no public lookup
        g.add_argument("--id", dest="node_id", default="0", help="node id (robot id for agents; default 0)")
    g.add_argument("--run", required=True, help="run id: every key lives under hs/RUN/")
    g.add_argument("--scenario", type=Path, help="resolved scenario (.json from the launcher) or a .toml")
    g.add_argument("--seed", type=int, default=None, help="seed (only with a .toml)")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, repeatable (only with a .toml)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, repeatable (default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, repeatable (peers listen so that they can mesh)")
    g.add_argument("--mode", choices=("client", "peer"), default="client", help="zenoh session mode")
    g.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="JSON5 zenoh config merged over the defaults (auth, TLS, remote router)")
    g.add_argument("--incarnation", type=int, default=None,
                   help="grows with each restart (default: derived from the clock)")
    g.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="run directory: DIR/rrd/{role}-{id}-{inc}.hsrec (rendered to .rrd at exit "
                        "without a launcher), DIR/state/...")
    g.add_argument("--realtime", type=float, default=0.0, metavar="X",
                   help="0 = lockstep (default); X > 0 = realtime at X times wall clock")
    g.add_argument("--sched", choices=sched.CHOICES, default="auto",
                   help="CPU scheduling policy: auto (SCHED_BATCH in lockstep, as started in realtime; "
                        "runtime/sched.py), batch, or inherit")
    g.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="stderr log level")
    g.add_argument("--no-record", action="store_true", help="do not write a Rerun file")
    g.add_argument("--connect-viewer", default=None, metavar="URL",
                   help="also stream the recording to a Rerun viewer at this gRPC URL")
    g.add_argument("--launcher-token", action="store_true",
                   help="expect the launcher's liveliness token and exit when it disappears")
    g.add_argument("--fault", dest="faults", action="append", default=[], metavar="SPEC",
                   help="fault spec, repeatable: drop|delay|duplicate:KEYPATTERN:VALUE apply here; "
                        "other kinds (kill:...) are the launcher's and are ignored")
    return parser


@dataclasses.dataclass(frozen=True)
class NodeArgs:
    """The parsed common node arguments."""

    run: str
    node_id: str = "0"
    scenario: Path | None = None
    seed: int | None = None
    overrides: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "client"
    zenoh_config: Path | None = None
    incarnation: int = 0
    out: Path | None = None
    realtime: float = 0.0
    log_level: str = "INFO"
    no_record: bool = False
    connect_viewer: str | None = None
    launcher_token: bool = False
    faults: tuple[str, ...] = ()
    sched: str = "auto"

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> NodeArgs:
        inc = ns.incarnation if ns.incarnation is not None else default_incarnation()
        return cls(
            run=keys.check_run_id(ns.run), node_id=str(getattr(ns, "node_id", getattr(ns, "id", "0"))),
            scenario=ns.scenario, seed=ns.seed, overrides=tuple(ns.overrides),
            connect=endpoints(ns.connect), listen=endpoints(ns.listen), mode=ns.mode,
            zenoh_config=ns.zenoh_config, incarnation=inc, out=ns.out, realtime=ns.realtime,
            log_level=ns.log_level, no_record=ns.no_record, connect_viewer=ns.connect_viewer,
            launcher_token=ns.launcher_token, faults=tuple(ns.faults), sched=ns.sched)

    @property
    def lockstep(self) -> bool:
        return self.realtime <= 0

    def bus_config(self, fault_seed: int = 0) -> BusConfig:
        return BusConfig(self.run, connect=self.connect, listen=self.listen, mode=self.mode,
                         zenoh_config=self.zenoh_config, faults=self.faults, fault_seed=fault_seed)


def default_incarnation() -> int:
    """A start stamp in microseconds: grows with each restart of the same node."""
    return time.time_ns() // 1000


def parse_node_args(argv: Sequence[str] | None = None, prog: str | None = None,
                    description: str | None = None) -> NodeArgs:
    p = argparse.ArgumentParser(prog=prog, description=description)
    add_node_args(p)
    ns = p.parse_args(argv)
    try:
        return NodeArgs.from_namespace(ns)
    except ValueError as exc:
        p.error(str(exc))
        raise  # p.error exits; this line keeps type checkers content


def setup_logging(role: str, node_id: str, level: str = "INFO") -> None:
    """Log to stderr as ``HH:MM:SS.mmm role/id LEVEL name: message`` (the launcher captures stderr)."""
    fmt = f"%(asctime)s.%(msecs)03d {role}/{node_id} %(levelname)s %(name)s: %(message)s"
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter(fmt, datefmt="%H:%M:%S"))
    root.addHandler(h)
    root.setLevel(level)


def fault_seed(scenario: Scenario | None, role: str, node_id: str) -> int:
    """A seed for this node's bus faults: the scenario seed mixed with role and id."""
    import zlib

    base = scenario.seed if scenario is not None else 0
    return (int(base) * 1_000_003 + zlib.crc32(f"{role}/{node_id}".encode())) % (2**63)


class Node:
    """Base of a process shell: see the module docstring for the lifecycle."""

    role: str = "node"  # the class's; a shell may take another for itself (the bridge as robot I's agent)
    needs_truth: ClassVar[bool] = False  # True: self.scenario is the full scenario (world only)

    def __init__(self, args: NodeArgs, extra: argparse.Namespace | None = None):
        self.args = args
        self.extra = extra  # the role's own arguments, if its parser added any
        self.callback_profiler: Any = None  # a cProfile.Profile under HYSENSE_PROFILE (see profiled)
        self.run_id = args.run
        self.node_id = args.node_id
        self.incarnation = args.incarnation
        self.log = logging.getLogger(f"hysense.{self.role}")
        self.stop_event = threading.Event()
        self.stop_reason = ""
        self.scenario: Scenario | None = None  # loaded in run() (None: the node was given none)
        self.bus: Bus = None  # type: ignore[assignment]  # set in run()
        self.rec: Any = None
        self._launcher_seen = False

    # --------------------------------------------------------------- hooks for subclasses

    def setup(self) -> None:
        """Declare subscriptions and queryables. The bus is open; the token is not declared yet."""

    def loop(self) -> None:
        """The role's work. Return when ``self.stopping``. The default just waits for shutdown."""
        while not self.stop_event.wait(0.5):
            pass

    def teardown(self) -> None:
        """Runs after loop() returned (or raised), before the recording and the bus close."""

    def on_peer(self, peer: Peer, alive: bool) -> None:
        """A liveliness token appeared or vanished (Zenoh's thread: keep it quick)."""

    # --------------------------------------------------------------- services

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def stop(self, reason: str) -> None:
        """Ask the loop to end (thread-safe, idempotent)."""
        if not self.stop_event.is_set():
            self.stop_reason = reason
            self.log.info("stopping: %s", reason)
            self.stop_event.set()

    def sleep(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if the node is stopping."""
        return self.stop_event.wait(seconds)

    RESUME_WAIT: ClassVar[float] = 1.0  # s to wait, once connected, for the others of a barrier all of whom vanished

    def through_outage(self, back: Callable[[list[Peer]], bool]) -> bool:
        """(Lockstep.) Every participant a barrier waited for vanished at once: in an outage (the
        router gone, our link cut) each process sees every token vanish, its own too, and that is no
        death. Wait while our own token is gone, then up to :attr:`RESUME_WAIT` for ``back(live
        peers)``; our own token vanishing meanwhile (its event can come after the others') starts
        the wait again. True if they are back (False: gone, or stopping)."""
        me = Peer(self.role, str(self.node_id), self.incarnation)
        deadline = time.monotonic() + self.RESUME_WAIT
        while not self.stopping:
            peers = self.bus.live()
            if me not in peers:
                deadline = time.monotonic() + self.RESUME_WAIT
            elif back(peers):
                return True
            elif time.monotonic() >= deadline:
                return False
            self.stop_event.wait(0.02)
        return False

    def profiled_callback(self, fn: Callable[[T], None]) -> Callable[[T], None]:
        """``fn`` for a Zenoh thread: profiled through ``callback_profiler`` under HYSENSE_PROFILE
        (cProfile sees the loop's thread only; see :func:`profiled`)."""
        def run(item: T) -> None:
            prof = self.callback_profiler
            if prof is None:
                return fn(item)
            prof.enable()
            try:
                fn(item)
            finally:
                prof.disable()
        return run

    def load_scenario(self) -> Scenario | None:
        if self.args.scenario is None:
            return None
        sc = load_scenario(self.args.scenario, self.args.seed, list(self.args.overrides))
        return sc if self.needs_truth else sc.public()

    # --------------------------------------------------------------- lifecycle

    def _on_control(self, key: str, msg: Control) -> None:
        if msg.cmd == "shutdown":
            self.stop(f"shutdown requested{': ' + msg.reason if msg.reason else ''}")

    LAUNCHER_GRACE: ClassVar[float] = 10.0  # s the launcher's token may be gone (a cut link) before we exit

    def _on_peer(self, peer: Peer, alive: bool) -> None:
        if trace.ENABLED:
            trace.event(f"peer{'+' if alive else '-'}:{peer.role}/{peer.id}", peer.incarnation)
        if peer.role == "launch":
            if alive:
                self._launcher_seen = True
            elif self._launcher_seen and not self.bus.live("launch"):
                # a launcher that died is gone for good; a router restart or a cut link looks the same: wait
                timer = threading.Timer(self.LAUNCHER_GRACE, self._launcher_check)
                timer.daemon = True
                timer.start()
        try:
            self.on_peer(peer, alive)
        except Exception:
            self.log.exception("on_peer failed")

    def _write_rejected(self) -> None:
        """Leave the per-key count of refused messages in DIR/state/ for the launcher's result.json."""
        if self.args.out is None:
            return
        import json

        path = Path(self.args.out) / "state" / f"rejected-{self.role}-{self.node_id}-{self.incarnation}.json"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(dict(self.bus.rejected)))
        except OSError as exc:
            self.log.warning("could not write %s: %s", path, exc)

    def _launcher_check(self) -> None:
        if not self.stopping and not self.bus.closed and not self.bus.live("launch"):
            self.stop(f"launcher token vanished (gone for {self.LAUNCHER_GRACE:g} s)")

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum: int, frame: object) -> None:
            self.stop(f"signal {signal.Signals(signum).name}")

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def _launcher_deadline(self) -> float | None:
        if not self.args.launcher_token:
            return None
        wait = 60.0
        if self.scenario is not None:
            wait = float(self.scenario.world.startup_timeout)
        return time.monotonic() + wait

    def _watch_launcher(self, deadline: float) -> None:
        while not self.stop_event.wait(0.2):
            if self._launcher_seen:
                return
            if time.monotonic() > deadline:
                self.stop("no launcher token appeared (--launcher-token)")
                return

    def run(self) -> int:
        policy = sched.apply(self.args.sched, self.args.lockstep)  # before Zenoh starts its threads
        setup_logging(self.role, self.node_id, self.args.log_level)
        self._install_signals()
        try:
            self.scenario = self.load_scenario()
        except (ScenarioError, OSError) as exc:
            self.log.error("bad scenario: %s", exc)
            return EXIT_USAGE
        try:
            parse_faults(self.args.faults, self.scenario.robots.count if self.scenario is not None else None)
        except FaultSpecError as exc:
            self.log.error("%s", exc)
            return EXIT_USAGE
        seed = fault_seed(self.scenario, self.role, self.node_id)
        try:
            self.bus = Bus(self.args.bus_config(seed), self.role, self.node_id, self.incarnation)
        except Exception as exc:  # zenoh.ZError: no router, bad config, bad endpoint
            self.log.error("cannot open the bus: %s: %s", type(exc).__name__, exc)
            return EXIT_BUS
        code = EXIT_OK
        try:
            self.rec = open_recording(self.run_id, self.role, self.node_id, self.incarnation, self.args.out,
                                      enabled=not self.args.no_record,
                                      connect_viewer=self.args.connect_viewer,
                                      render_at_close=not self.args.launcher_token)
            self.bus.subscribe(keys.control(self.run_id), Control, self._on_control)
            self.bus.watch_alive(self._on_peer)
            self.setup()
            self.bus.declare_alive()
            self.log.info("ready (incarnation %d, %s mode, scheduling %s)", self.incarnation,
                          "lockstep" if self.args.lockstep else f"realtime x{self.args.realtime:g}", policy)
            deadline = self._launcher_deadline()
            if deadline is not None:
                threading.Thread(target=self._watch_launcher, args=(deadline,), daemon=True,
                                 name="hysense-launcher-watch").start()
            if not self.stopping:
                self.loop()
        except Exception:
            self.log.exception("%s/%s failed", self.role, self.node_id)
            code = EXIT_ERROR
        finally:
            self.stop_event.set()
            try:
                self.teardown()
            except Exception:
                self.log.exception("teardown failed")
                code = code or EXIT_ERROR
            close_recording(self.rec)
            self.bus.close()
            if self.bus.rejected:
                self.log.info("rejected messages: %s", dict(self.bus.rejected))
            self._write_rejected()
            trace.dump(self.role, self.node_id)
            self.log.info("exit %d%s", code, f" ({self.stop_reason})" if self.stop_reason else "")
        return code

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        """Parse the common arguments and run; a subclass with extra arguments overrides this."""
        args = parse_node_args(argv, prog=f"hysense node {cls.role}")
        return profiled(cls(args))


def profiled(node: Node) -> int:
    """Run ``node``; with HYSENSE_PROFILE=DIR set, under cProfile, saved to DIR/{role}-{id}.prof.

    cProfile sees one thread: work a node does on a Zenoh thread (an agent acting on an observation
    there) goes through ``node.callback_profiler``, saved to DIR/{role}-{id}-zenoh.prof."""
    import os

    where = os.environ.get("HYSENSE_PROFILE")
    if not where:
        return node.run()
    import cProfile

    prof = cProfile.Profile()
    node.callback_profiler = cProfile.Profile()
    try:
        return prof.runcall(node.run)
    finally:
        os.makedirs(where, exist_ok=True)
        prof.dump_stats(str(Path(where) / f"{node.role}-{node.node_id}.prof"))
        if node.callback_profiler.getstats():
            node.callback_profiler.dump_stats(str(Path(where) / f"{node.role}-{node.node_id}-zenoh.prof"))

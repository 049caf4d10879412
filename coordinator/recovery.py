"""What the coordinator takes in between two plans, and whose log it reads: no bus, no threads of its own.

:class:`Intake` feeds the agents' liveliness changes and their reports to
:class:`coordinator.core.Coordinator`, decides whose log is to be read and how (:meth:`Intake.pulls`),
and reads them (the query is the shell's, handed in):

- **joins** (pulled, rebuilt from: ``on_log(recovery=True)``): an agent whose token appeared and that
  is unknown, not live, of a newer incarnation, or of an incarnation whose log was not pulled yet;
  and a live incarnation whose log was never pulled (its first report came before its token, so
  its token did not look new), for whatever its predecessor logged and did not report. A join also
  makes the next plan carry the whole map and coverage grid (coordinator/step.py);
- **repairs** (pulled, ``recovery=False``): an agent with a gap (a report of its incarnation lost,
  its k jumped, or poses its coverage lacks) that is not a join;
- **dead** (read from its file, :func:`persisted_log`, when the file is on this host): an agent
  whose token vanished with no incarnation of it live, that is not a join: what it logged and never
  reported is fused even if it never comes back, or comes back after the mission.

At a (re)start, :meth:`Intake.recover` pulls every live agent's log and reads every other robot's
file before the first plan. Every list is sorted by robot id, so logs merge in the same order
whatever order the tokens and reports came in. A log that was pulled, or asked for and not
answered, counts as pulled for its incarnation (a join or a gap asks again).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from hysense.coordinator.core import Coordinator
from hysense.runtime.agentlog import log_path, merged, scan_agent_log
from hysense.runtime.lockstep import Peers
from hysense.runtime.messages import AgentLog, Report

Query = Callable[[int], Sequence[AgentLog]]  # robot → the replies of its log queryable (raises if the query fails)


@dataclasses.dataclass(frozen=True)
class Pulls:
    """The logs to read before the next plan (module docstring), each sorted by robot."""

    joins: tuple[int, ...] = ()
    repairs: tuple[int, ...] = ()
    dead: tuple[int, ...] = ()


@dataclasses.dataclass(frozen=True)
class Persisted:
    """What an agent's file held: its log merged into one (None: no record of it), the bytes dropped."""

    path: Path
    log: AgentLog | None
    dropped: int = 0
    cut_tail: int = 0
    corrupt: int = 0


def persisted_log(out: Path | None, robot: int) -> Persisted | None:
    """Agent ``robot``'s measurement log as it persisted it (``out/state/agent-{id}.msgpack``; a cut
    tail and corrupt records are dropped and counted), or None when there is no such file here."""
    if out is None:
        return None
    path = log_path(out, robot)
    try:
        data = path.read_bytes()
    except OSError:
        return None
    scan = scan_agent_log(data)
    return Persisted(path, merged(scan.records, robot), scan.dropped_bytes, scan.cut_tail, scan.corrupt_bytes)


class Intake:
    """Liveliness and reports into ``core``, and the logs they call for (module docstring).

    ``agents``: the agents' tokens; ``query``: asks robot i's log queryable; ``out``: the run's
    directory (agents' files under ``out/state``); ``lock`` guards the core (a log is asked for
    without holding it)."""

    def __init__(self, core: Coordinator, agents: Peers[int], query: Query, out: Path | None = None,
                 lock: threading.Lock | None = None, log: logging.Logger | None = None):
        self.core = core
        self.agents = agents
        self.query = query
        self.out = out
        self.lock = lock or threading.Lock()
        self.log = log or logging.getLogger("hysense.coordinator")
        self.pulled: dict[int, int] = {}  # robot → the newest incarnation whose log was pulled (or asked for)
        self._joins: set[int] = set()
        self._gaps: set[int] = set()
        self._gone: set[int] = set()

    # ------------------------------------------------------------------ decisions (caller holds the lock)

    def peer(self, rid: int, incarnation: int, alive: bool) -> None:
        """Agent ``rid``'s token of ``incarnation`` appeared (``alive``) or vanished."""
        core = self.core
        if alive:
            known = core.robots.get(rid)
            if known is None or incarnation > known.incarnation or not known.live \
                    or incarnation > self.pulled.get(rid, -1):
                self._joins.add(rid)
            core.on_robot_joined(rid, incarnation)
        elif rid not in self.agents.live():
            core.on_robot_lost(rid, incarnation)
            self._gone.add(rid)

    def merge(self, reports: Iterable[Report]) -> None:
        """Merge ``reports`` into the core in the order given: the report join's (k, robot) order, not
        of arrival (the merge order decides the registry's order of new objects and the bits of the
        belief sums: floating-point addition does not associate); remember the gaps they show."""
        for rep in reports:
            if self.core.on_report(rep):
                self._gaps.add(rep.robot)

    def pulls(self) -> Pulls:
        """The logs to read now (module docstring); forgets them."""
        live = self.agents.live()
        joins = self._joins | {rid for rid, r in self.core.robots.items()
                               if rid in live and r.incarnation > self.pulled.get(rid, -1)}
        out = Pulls(tuple(sorted(joins)), tuple(sorted(self._gaps - joins)), tuple(sorted(self._gone - joins)))
        self._joins, self._gaps, self._gone = set(), set(), set()
        return out

    # ------------------------------------------------------------------ reading logs (takes the lock)

    def absorb(self, peers: queue.SimpleQueue[tuple[int, int, bool]], reports: Callable[[], Iterable[Report]]) -> Pulls:
        """Every liveliness change queued in ``peers`` (robot, incarnation, alive), then every report
        ``reports()`` hands out, into the core; then the logs they call for are read. Returns those."""
        with self.lock:
            while True:
                try:
                    rid, inc, alive = peers.get_nowait()
                except queue.Empty:
                    break
                self.peer(rid, inc, alive)
            self.merge(reports())
            todo = self.pulls()
        for rid in todo.joins:
            self.pull(rid, recovery=True)
        for rid in todo.repairs:
            self.pull(rid, recovery=False)
        for rid in todo.dead:
            self.read_dead(rid)
        return todo

    def pull(self, robot: int, recovery: bool) -> int:
        """Ask ``robot``'s log and merge it. Returns the measurements new to the core."""
        try:
            logs = self.query(robot)
        except Exception as exc:
            self.log.warning("log of robot %d: query failed: %s", robot, exc)
            return 0
        if not logs:
            self.log.warning("log of robot %d: no reply", robot)
        with self.lock:
            if not logs:  # not asked again for this incarnation (a join or a gap asks again)
                inc = self.agents.newest(robot)
                if inc is not None:
                    self.pulled[robot] = max(self.pulled.get(robot, -1), inc)
            n = 0
            for lg in logs:
                if lg.robot == robot:
                    n += self.core.on_log(lg, recovery=recovery)
                    self.pulled[robot] = max(self.pulled.get(robot, -1), lg.incarnation)
            return n

    def read_dead(self, robot: int) -> int:
        """Merge what agent ``robot`` persisted, when its file is here and no incarnation of it is live."""
        got = persisted_log(self.out, robot)
        if got is not None and got.dropped:
            self.log.warning("%s: %d byte(s) dropped (%d of a cut tail, %d corrupt)", got.path, got.dropped,
                             got.cut_tail, got.corrupt)
        if got is None or got.log is None:
            return 0
        with self.lock:
            if robot in self.agents.live():  # it came back meanwhile: its log is pulled from it
                return 0
            return self.core.on_log(got.log, recovery=True)

    def recover(self, robots: int) -> tuple[int, int]:
        """At a (re)start: pull every live agent's log, read the files of robots 0..``robots``−1 that are
        not live, and take the live ones as joined. Returns (measurements recovered, logs pulled)."""
        live = sorted(self.agents.live())
        total = sum(self.pull(rid, recovery=True) for rid in live)
        total += sum(self.read_dead(rid) for rid in range(robots) if rid not in live)
        with self.lock:
            for rid in live:
                inc = self.agents.newest(rid)
                if inc is not None:
                    self.core.on_robot_joined(rid, inc)
        return total, len(live)

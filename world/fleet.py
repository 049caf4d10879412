"""The robots' agents as the world sees them (no bus: world/node.py feeds it from its handlers):
who is live, by incarnation (:class:`runtime.lockstep.Peers`), their commands joined by k
(:class:`runtime.join.Join`: exact in lockstep, latest in realtime), the commands refused, and what
each tick applies (:func:`world.sim.drive`). Also who the world waits for before tick 0, and
whether anyone is there to tick for.

A command is taken only on its own robot's key, for a robot of the scenario, from the newest
incarnation seen for that robot; one from an older incarnation is refused and counted
(``Truth.ignored_commands``). A new incarnation starts from its own commands: its predecessor's
newest is forgotten, so its robot stops until it commands.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Protocol

from hysense.runtime.join import Join
from hysense.runtime.lockstep import Peers
from hysense.runtime.messages import Command
from hysense.runtime.records import Level
from hysense.world.sim import drive

if TYPE_CHECKING:
    from hysense.runtime.bus import Peer


class Fleet:
    """The agents of ``n`` robots (thread-safe: Zenoh's handlers offer, the world's loop steps).
    ``n`` may be set later (a shell's handlers run before it loads the scenario: none is a robot)."""

    def __init__(self, n: int, lockstep: bool, timeout: float = 0.0, stop: threading.Event | None = None):
        self.n = n
        self.agents: Peers[int] = Peers()
        # Command k of every robot observed at k and live (lockstep), or the newest of each (realtime)
        self.cmds: Join[int, Command] = Join(self.live, timeout, stop=stop,
                                             policy="exact" if lockstep else "latest")
        self._lock = threading.Lock()  # the offers, the counts and the events; taken before the Peers' lock
        self.ignored_commands = 0
        self.held_ticks = 0  # ticks a barrier timed out on (the missing robots held their last command)
        self.watchdog_stops = 0  # robot-ticks a live robot was stopped for a stale command
        self._events: list[tuple[Level, str]] = []

    def live(self) -> list[int]:
        """Robots whose newest agent incarnation holds a liveliness token."""
        return sorted(r for r in self.agents.live() if r < self.n)

    def on_token(self, agent_id: str, incarnation: int, alive: bool) -> None:
        """An agent's liveliness token appeared or vanished (an id that is no robot index is ignored);
        the caller then pokes ``cmds`` (a wait re-evaluates who is owed)."""
        try:
            r = int(agent_id)
        except ValueError:
            return
        with self._lock:
            if r >= 0 and self.agents.update(r, incarnation, alive):
                self.cmds.forget(r)  # a new incarnation starts from its own commands
            self._events.append(("INFO" if alive else "WARN",
                                 f"agent {agent_id} incarnation {incarnation} {'joined' if alive else 'lost'}"))

    def on_command(self, robot: int | None, msg: Command) -> bool:
        """``msg`` came on robot ``robot``'s key (None: no robot's): is it taken? A taken Command k
        also says its agent holds the measurements of its observations up to k (``WorldSim.ack``)."""
        if robot is None or robot != msg.robot or not 0 <= robot < self.n:
            return False
        with self._lock:
            if not self.agents.current(robot, msg.incarnation):
                self.ignored_commands += 1
                return False
            self.cmds.offer(msg.k, robot, msg)
        return True

    def applied(self, k: int, timeout_ticks: int) -> tuple[dict[int, tuple[float, float]], list[int]]:
        """The (v, w) of every robot for tick k from each one's newest command (:func:`world.sim.drive`),
        and the live robots the watchdog stopped (counted)."""
        newest = self.cmds.latest()
        cmds, stopped = drive(k, {r: (m.k, m.v, m.w) for r, m in newest.items()}, timeout_ticks,
                              set(self.live()), self.n)
        with self._lock:
            self.watchdog_stops += len(stopped)
        return cmds, stopped

    def held(self) -> None:
        """A barrier timed out: the missing robots hold their last command this tick."""
        with self._lock:
            self.held_ticks += 1

    def counts(self) -> dict[str, int]:
        """What the truth reports of the fleet (``WorldSim.truth``'s keyword arguments)."""
        with self._lock:
            return {"ignored_commands": self.ignored_commands, "watchdog_stops": self.watchdog_stops,
                    "held_ticks": self.held_ticks}

    def summary(self) -> str:
        """The counts in a line (the world logs it when ticking ends)."""
        c = self.counts()
        return (f"{c['held_ticks']} ticks held; {c['watchdog_stops']} watchdog stops; "
                f"{c['ignored_commands']} commands of an older incarnation ignored")

    def take_events(self) -> list[tuple[Level, str]]:
        """The (level, text) of the tokens seen since the last call (for the recording)."""
        with self._lock:
            events, self._events = self._events, []
        return events


def everyone_here(peers: Iterable[Peer], n: int) -> bool:
    """Are the coordinator and the agents of robots 0 … n−1 among ``peers``?"""
    return all_of(peers, range(n))


def all_of(peers: Iterable[Peer], robots: Iterable[int]) -> bool:
    """Are the coordinator and the agents of ``robots`` among ``peers``?"""
    peers = list(peers)
    agents = {p.id for p in peers if p.role == "agent"}
    return any(p.role == "coordinator" for p in peers) and all(str(i) in agents for i in robots)


def someone_live(peers: Iterable[Peer]) -> bool:
    """Is an agent or the coordinator among ``peers``? In lockstep the world pauses while none is
    (the router is gone, or a link is cut): stepping on alone would race sim time ahead of them."""
    return any(p.role in ("agent", "coordinator") for p in peers)


class Liveliness(Protocol):
    """What :func:`wait_everyone` reads of the bus (runtime.bus.Bus has both)."""

    def live(self) -> list[Peer]: ...

    def wait_live(self, predicate: Callable[[list[Peer]], bool], timeout: float,
                  stop: threading.Event | None = None) -> bool: ...


def wait_everyone(bus: Liveliness, n: int, quiet: float, stop: threading.Event | None = None) -> bool:
    """Wait until :func:`everyone_here` (True), or until ``quiet`` s pass with no process appearing
    that had not been seen (False): each newcomer restarts the wait, so a fleet that starts slowly
    but steadily is waited for, and one that stalls is not waited for forever."""
    seen: set[Peer] = set()
    while stop is None or not stop.is_set():
        seen |= set(bus.live())
        known = frozenset(seen)

        def settled(peers: list[Peer], known: frozenset[Peer] = known) -> bool:
            return everyone_here(peers, n) or not known.issuperset(peers)

        if bus.wait_live(settled, quiet, stop=stop):
            if everyone_here(bus.live(), n):
                return True
            continue  # a newcomer: the quiet period starts again
        return False
    return False


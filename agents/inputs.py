"""What an agent holds from its coordinator between ticks, and when a tick may go ahead (no bus:
agents/node.py feeds it from its handlers and hands a tick's part to ``AgentCore.act``).

The coordinator's input to tick k is Plan k−1 with the known map and, exploring by frontier, the
coverage grid it was made with (a plan carries them whenever they changed). :class:`CoordInputs`
joins the plans by k (:class:`runtime.join.Join`, exact: Observation k waits for Plan k−1 while a
coordinator is owed and in step, :func:`agents.core.in_step`), keeps the newest plan
(:func:`agents.core.newer_plan`), every map received since the last tick (the core adds their
obstacles; adding is idempotent) and the newest coverage grid, and hands them over as one
:class:`TickInputs` (:meth:`CoordInputs.take`). A plan that names a map version never received (a
plan lost for good: never in a run without faults) leaves the agent ``behind`` until a map comes,
which the shell then asks the latched ``coord/map`` for.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Literal

from hysense.agents import frontier
from hysense.agents.core import in_step, newer_plan
from hysense.runtime.join import Join
from hysense.runtime.messages import Coverage, Plan
from hysense.runtime.messages import KnownMap as KnownMapMsg


@dataclasses.dataclass(frozen=True)
class TickInputs:
    """The coordinator's part of one tick: the newest plan, the maps since the last tick, the grid."""

    plan: Plan | None
    maps: tuple[KnownMapMsg, ...]
    coverage: frontier.CoverageView | None


class CoordInputs:
    """What came from the coordinator (thread-safe: Zenoh's handlers offer, the acting thread takes).
    ``coordinator_live``: does a coordinator hold a liveliness token (one never seen is presumed
    to, :meth:`coordinator_owed`)? ``timeout``: how long a wait
    for a plan lasts (the step timeout); ``stop`` ends a wait."""

    def __init__(self, coordinator_live: Callable[[], bool], timeout: float = 0.0,
                 stop: threading.Event | None = None) -> None:
        self.coordinator_live = coordinator_live
        self.plans: Join[str, Plan] = Join(self._participants, timeout, stop=stop, keep=8)
        self._lock = threading.Lock()
        self._plan: Plan | None = None
        self._maps: list[KnownMapMsg] = []  # since the last take
        self._map_version = -1  # of the newest map received
        self._behind = False  # the newest plan names a map not received since
        self._coverage: frontier.CoverageView | None = None
        self.coordinators: set[int] = set()  # the coordinator incarnations seen
        # a coordinator is owed before any is seen (only by an agent there from tick 0: observed), until
        # a plan wait times out
        self._presumed = True
        self._first_k: int | None = None  # the first observation's k

    @property
    def plan(self) -> Plan | None:
        """The newest plan (None before the first)."""
        with self._lock:
            return self._plan

    @property
    def behind(self) -> bool:
        """Does the newest plan name a map version that has not come (with it, or since)?"""
        with self._lock:
            return self._behind

    def missing_map(self) -> int | None:
        """The map version the newest plan names when ``behind`` (else None)."""
        with self._lock:
            return self._plan.obstacles_version if self._behind and self._plan is not None else None

    # ------------------------------------------------------------------ the join

    def coordinator_owed(self) -> bool:
        """Is a coordinator to plan for us? Its token is live, or none has been seen yet: the world
        ticks only once *it* sees one, and under load this process's liveliness handler can lag
        behind that (a lockstep tick acted on without its plan parts from the run's one trajectory,
        and agents that ran ahead of their coordinator stay ahead). A plan wait that times out
        before any coordinator was seen ends the presumption (a world that started without one).
        The one place that decides it: the join's participants and :meth:`in_step` both ask here."""
        return bool(self.coordinator_live()) or (self._presumed and not self.coordinators)

    def observed(self, k: int) -> None:
        """Observation k arrived. The presumption of :meth:`coordinator_owed` holds for an agent whose
        first observation is tick 0: the world ticks 0 only once it sees every token, a coordinator's
        included. An agent that joins later (a restart) cannot know one is there, and waiting for a
        plan from one that is not (killed too, and not back yet) would hold the world's tick."""
        with self._lock:
            if self._first_k is None:
                self._first_k = k
                if k > 0:
                    self._presumed = False

    def _participants(self) -> list[str]:
        return ["coordinator"] if self.coordinator_owed() else []

    def in_step(self, k: int) -> bool:
        """Does Observation k wait for Plan k−1 (:func:`agents.core.in_step` on the newest plan)?"""
        return in_step(k, self.plan, self.coordinator_owed())

    def ready(self, k: int) -> bool:
        """Is everything Observation k waits for here (Plan k−1 of a live coordinator in step, and
        the map it names)?"""
        if not self.in_step(k) or not self.plans.owed():
            return True
        return self.plans.complete(k - 1) and not self.behind

    def wait(self, k: int) -> bool:
        """Wait for Plan k−1 if Observation k waits for it (up to ``plans.timeout``); False if it did
        not come (the tick then acts on the last plan)."""
        if not self.in_step(k):
            return True
        _, missing = self.plans.wait(k - 1)
        if missing and not self.coordinators:
            self._presumed = False
        return not missing

    def to_fetch(self, k: int, newest_obs: int) -> Literal["obs", "plan"] | None:
        """What to fetch when asked for our message k before we sent it (:func:`to_fetch`)."""
        return to_fetch(k, newest_obs, self.in_step(k), self.plans.complete(k - 1))

    # ------------------------------------------------------------------ what arrives

    def on_plan(self, msg: Plan) -> None:
        """A plan (published, or fetched after a loss), with the map and grid it carries, if any."""
        with self._lock:
            if newer_plan(self._plan, msg):
                self._plan = msg
            if msg.known_map is not None:
                self._take_map(msg.known_map)
            if msg.coverage is not None and (self._coverage is None or msg.coverage.version >= self._coverage.version):
                self._coverage = frontier.view_of(msg.coverage)
            if msg is self._plan and msg.obstacles_version > self._map_version:
                self._behind = True
        self.plans.offer(msg.k, "coordinator", msg)

    def on_latched(self, msg: KnownMapMsg | Coverage) -> None:
        """The answer of the latched ``coord/map`` or ``coord/coverage`` (asked before the first plan,
        and when behind): a map is taken, a grid if it is newer than the one held."""
        with self._lock:
            if isinstance(msg, KnownMapMsg):
                self._take_map(msg)
            elif self._coverage is None or msg.version > self._coverage.version:
                self._coverage = frontier.view_of(msg)

    def _take_map(self, msg: KnownMapMsg) -> None:
        """(Lock held.) A map for the next tick (its obstacles are added then)."""
        self._maps.append(msg)
        self._map_version = max(self._map_version, msg.version)
        self._behind = False

    def take(self) -> TickInputs:
        """What the tick about to be acted on gets: the maps are handed over once."""
        with self._lock:
            maps, self._maps = tuple(self._maps), []
            return TickInputs(self._plan, maps, self._coverage)

    def coordinator_appeared(self, incarnation: int) -> bool | None:
        """A coordinator's liveliness token: None if its incarnation was seen before, else whether it
        is the first incarnation seen (``AgentCore.coordinator_appeared`` decides on a re-send)."""
        with self._lock:
            if incarnation in self.coordinators:
                return None
            self.coordinators.add(incarnation)
            return len(self.coordinators) == 1


def to_fetch(k: int, newest_obs: int, in_step: bool, plan_in: bool) -> Literal["obs", "plan"] | None:
    """Asked for our message k before we sent it (docs/PROTOCOL.md §5): what we miss, from its own
    sender. ``newest_obs``: the newest observation received; ``in_step``: Observation k waits for
    Plan k−1 (:func:`agents.core.in_step`); ``plan_in``: Plan k−1 is here. Observation k from the
    world if it has not come, else Plan k−1 from the coordinator if it is owed and missing."""
    if newest_obs < k:
        return "obs"
    if newest_obs == k and in_step and not plan_in:
        return "plan"
    return None


@dataclasses.dataclass
class ShellStats:
    """What the agent's shell measures, logged at teardown."""

    t_act: float = 0.0  # s spent acting (core, puts and recording)
    t_viz: float = 0.0  # s of it spent recording
    map_asks: int = 0  # plans that named a map never received (then asked coord/map for)

    def line(self, ticks: int, tree_updates: int, plan_timeouts: int) -> str:
        """The teardown's line, with the core's tick and tree-update counts and the plan join's timeouts."""
        return (f"{ticks} ticks: {1e3 * self.t_act / max(ticks, 1):.2f} ms per tick "
                f"({100 * self.t_viz / max(self.t_act, 1e-9):.0f}% of it Rerun logging), {tree_updates} tree "
                f"updates, {plan_timeouts} plan waits timed out, {self.map_asks} maps asked for")

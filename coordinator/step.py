"""What the coordinator sends for step k, decided without a bus.

:meth:`PlanOut.step` calls the core as every engine does (``make_plan(k)``, ``done(k)``,
``drain_events()``, in that order) and adds what goes out with it: Plan k carries the known map it
was made with when that changed, and, exploring by frontier, the coverage grid likewise; the first
plan and the first one after an agent joined carry both in full (:meth:`PlanOut.joined`), so an
agent's whole input from the coordinator is one message whatever it got before. The map and the
grid also go out alone on their latched keys when they changed.

:class:`Repeats` is Done's schedule: put a few times a little apart once known, and kept for its
queryable, since Done is the one message that is not sent again with every tick.
"""

from __future__ import annotations

import dataclasses

import msgspec

from hysense.coordinator.core import Coordinator, Event
from hysense.runtime.messages import Coverage, Done, KnownMap, Message, Plan, Status


def plan_with(plan: Plan, known_map: KnownMap | None, coverage: Coverage | None) -> Plan:
    """``plan`` carrying the map and the coverage grid it was made with (None: unchanged since the
    previous plan, which carried them): an agent's whole input from the coordinator in one message."""
    if known_map is None and coverage is None:
        return plan
    return msgspec.structs.replace(plan, known_map=known_map, coverage=coverage)


@dataclasses.dataclass(frozen=True)
class StepOut:
    """Step k's output: ``plan`` as the core made it, ``sent`` as it goes out (carrying map and grid),
    Done(k) once the mission ended, the core's events, and the map and the grid when they changed."""

    k: int
    plan: Plan
    sent: Plan
    done: Done | None
    events: list[Event]
    known_map: KnownMap | None
    coverage: Coverage | None


class PlanOut:
    """Step by step, what the coordinator sends (module docstring). ``frontier``: plans carry the
    coverage grid (``planner.explore = "frontier"``)."""

    def __init__(self, core: Coordinator, frontier: bool):
        self.core = core
        self.frontier = frontier
        self.map_msg = core.known_map()  # the latest map and grid (the latched keys' replies)
        self.map_version = core.reg.map_version
        self.cov_msg = core.coverage_message(0)
        self.cov_version = self.cov_msg.version
        self._whole = True  # the next plan carries the whole map (and grid): the first one

    def refresh_map(self) -> None:
        """The core's map as it stands (after recovery, before the first plan) becomes the latest."""
        self.map_msg = self.core.known_map()
        self.map_version = self.core.reg.map_version

    def joined(self) -> None:
        """An agent joined (or a new incarnation of one): the next plan carries the whole map and grid."""
        self._whole = True

    def step(self, k: int) -> StepOut:
        core = self.core
        plan = core.make_plan(k)
        done = core.done(k)
        events = core.drain_events()
        new_map = None
        if core.reg.map_version != self.map_version:
            self.map_version = core.reg.map_version
            new_map = self.map_msg = core.known_map()
        new_cov = None
        if core.coverage.version != self.cov_version:
            self.cov_version = core.coverage.version
            new_cov = self.cov_msg = core.coverage_message(k)
        whole, self._whole = self._whole, False
        sent = plan_with(plan, self.map_msg if new_map is not None or whole else None,
                         self.cov_msg if self.frontier and (new_cov is not None or whole) else None)
        return StepOut(k, plan, sent, done, events, new_map, new_cov)


class Repeats:
    """A message put ``times`` times, at least ``spacing`` seconds apart, once it is held (:meth:`hold`,
    the first one held stays), and kept for queries (``payload``): :meth:`due` says when."""

    def __init__(self, times: int, spacing: float):
        self.times = times
        self.spacing = spacing
        self.payload: bytes | None = None
        self.sent = 0
        self._last = -float("inf")

    def hold(self, msg: Message) -> None:
        if self.payload is None:
            self.payload = msg.encode()

    def due(self, now: float) -> bytes | None:
        """The payload if a copy is due at ``now`` (it is then counted as sent), else None."""
        if self.payload is None or self.sent >= self.times or now - self._last < self.spacing:
            return None
        self.sent += 1
        self._last = now
        return self.payload


def summary(core: Coordinator, asked: int, answered: int, srtt: float) -> tuple[Status, str]:
    """The coordinator's last Status and log line: what it fused, and how, and the reports it asked for
    (``asked``, ``answered``, their smoothed round trip ``srtt`` in s)."""
    status = core.status(max(core.k, 0))
    return status, (f"final: k={core.k}, {status.classified}/{status.goal} classified, "
                    f"{len(core.reg.measurements)} fused ({core.recovered_from} recovered, {core.repaired} repaired, "
                    f"{len(core.after_done)} taken after Done left out), refusion error "
                    f"{core.reg.refusion_error():.2g}; {asked} report(s) asked for ({answered} answered, round trip "
                    f"{1e3 * srtt:.2f} ms)")

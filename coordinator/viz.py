"""What the coordinator records (runtime/records.py); the recorder draws it.

- a :class:`BeliefRow` whenever a target's fused belief b_j changes (with H(X_j) and V_j);
- an :class:`Assignments` when the assignment changes, or every ``lines_every`` ticks (the lines
  follow the robots), the robots' positions and the targets' centroids resolved here;
- a :class:`Progress` per tick: targets classified and the team's distance so far (the recorder
  derives classified per metre, the coordinator's stand-in for η (30), which needs the truth);
- the :class:`runtime.messages.Coverage` grid (the cells G has seen, each robot's goal) when it
  changed, at most every ``lines_every`` ticks and at every flush (it changes nearly every tick);
- an :class:`Event` for each of the core's events (detections, classifications, robots lost and
  joined, recovery, gaps, done).

Everything is buffered and written every ``flush_every`` ticks and at close with one write: cheap on
the lockstep critical path. With a disabled recording (falsy ``rec``) every call returns at once.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from hysense.coordinator.core import Coordinator, Event
from hysense.runtime import geometry as geo
from hysense.runtime.messages import Coverage, Message, Plan
from hysense.runtime.records import AssignLine, Assignments, BeliefRow, Level, Progress
from hysense.runtime.records import Event as EventRecord

log = logging.getLogger("hysense.coordinator.viz")

_LEVELS: dict[str, Level] = {"info": "INFO", "warn": "WARN", "debug": "DEBUG"}


class CoordViz:
    def __init__(self, rec: Any, core: Coordinator, flush_every: int = 50, lines_every: int = 10):
        self.rec = rec
        self.core = core
        self.flush_every = max(1, flush_every)
        self.lines_every = max(1, lines_every)
        self._out: list[Message] = []
        self._last_belief: dict[int, tuple[float, ...]] = {}
        self._last_entry: dict[int, object] = {}
        self._last_assign: object = None
        self._last_lines_k = -(10**9)
        self._since_flush = 0
        self._coverage: Coverage | None = None  # the newest grid not yet written
        self._coverage_k = -(10**9)

    def log_tick(self, k: int, plan: Plan, events: list[Event]) -> None:
        """Everything for tick k (the plan just published and the events drained since the last)."""
        if not self.rec:
            return
        t = k * self.core.dt
        out = self._out
        for e in events:
            out.append(EventRecord.of(k, t, e.text, _LEVELS.get(e.level, "INFO")))
        last = self._last_belief
        seen = self._last_entry
        for pt in plan.targets:
            if seen.get(pt.id) is pt:  # the coordinator reuses an unchanged target's entry: nothing new
                continue
            seen[pt.id] = pt
            key = tuple(round(p, 6) for p in pt.belief)
            if last.get(pt.id) != key:
                last[pt.id] = key
                out.append(BeliefRow(k, t, pt.id, [float(p) for p in pt.belief], float(pt.entropy), float(pt.value)))
        assign_key = tuple(sorted((r, tuple(ts)) for r, ts in plan.assignments.items()))
        if assign_key != self._last_assign or k - self._last_lines_k >= self.lines_every:
            self._last_assign = assign_key
            self._last_lines_k = k
            out.append(Assignments(k, t, self._lines(plan)))
        out.append(Progress(k, t, int(plan.classified), float(self.core.total_distance())))
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self.flush()

    def coverage(self, msg: Coverage) -> None:
        """The coverage grid just published (it changed)."""
        if not self.rec:
            return
        self._coverage = msg
        if msg.k - self._coverage_k >= self.lines_every:
            self._write_coverage()

    def _write_coverage(self) -> None:
        if self._coverage is not None:
            self._out.append(self._coverage)
            self._coverage_k = self._coverage.k
            self._coverage = None

    def _lines(self, plan: Plan) -> list[AssignLine]:
        centroids = {pt.id: geo.centroid(np.asarray(pt.polygon, dtype=float)) for pt in plan.targets}
        lines = []
        for r, ts in sorted(plan.assignments.items()):
            pos = self.core.position(r)
            if pos is None:
                continue
            for j in ts:
                if j in centroids:
                    c = centroids[j]
                    lines.append(AssignLine(int(r), int(j), (float(pos[0]), float(pos[1])),
                                            (float(c[0]), float(c[1]))))
        return lines

    def flush(self) -> None:
        """Write what is buffered with one write."""
        self._since_flush = 0
        self._write_coverage()
        out, self._out = self._out, []
        if out and self.rec:
            self.rec.write_all(out)

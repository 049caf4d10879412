"""Rerun logging of the coordinator (DESIGN §9): beliefs, entropies, values, assignments, metrics, events.

Entities (docs/INTERNALS.md):

- ``coordinator/beliefs/{j}``: BarChart of b_j(x), logged when the belief changes;
- ``coordinator/entropy/{j}``, ``coordinator/value/{j}``: H(X_j) and V_j in bits (time series);
- ``coordinator/assignments``: LineStrips2D from each robot to the centroid of each target assigned
  to it, labelled ``r→j``, logged when the assignment changes or about once per second of sim time;
- ``metrics/classified`` and ``metrics/classified_per_metre`` — classified targets per metre travelled
  so far, the coordinator's stand-in for η (30), which needs the truth it does not have: the series
  is named so (SeriesLines name "classified per metre (truth unknown)");
- ``events``: TextLog of detections, classifications, robots lost and joined, recovery, gaps, done.

Cheap: the series are buffered and sent with ``send_columns`` every ``flush_every`` ticks and at close;
bar charts and assignment lines are logged on change only. With a disabled recording (falsy ``rec``)
every call returns at once.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from typing import Any

import numpy as np

from coordinator.core import Coordinator, Event
from runtime import geometry as geo
from runtime.messages import Plan
from runtime.recording import SIM_TIME, TICK, set_time

log = logging.getLogger("hysense.coordinator.viz")

_LEVELS = {"info": "INFO", "warn": "WARN", "debug": "DEBUG"}


class CoordViz:
    def __init__(self, rec: Any, core: Coordinator, flush_every: int = 20, lines_every: int = 10):
        self.rec = rec
        self.core = core
        self.flush_every = max(1, flush_every)
        self.lines_every = max(1, lines_every)
        self._series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
        self._last_belief: dict[int, tuple[float, ...]] = {}
        self._last_assign: object = None
        self._last_lines_k = -(10**9)
        self._since_flush = 0
        self._rr: Any = None
        if rec:
            import rerun as rr

            self._rr = rr
            self._static()

    def _static(self) -> None:
        rr = self._rr
        self.rec.log("metrics/classified", rr.SeriesLines(names=["classified targets"]), static=True)
        self.rec.log("metrics/classified_per_metre",
                     rr.SeriesLines(names=["classified per metre (truth unknown)"]), static=True)

    def _add(self, path: str, k: int, t: float, v: float) -> None:
        self._series[path].append((k, t, float(v)))

    def log_tick(self, k: int, plan: Plan, events: list[Event]) -> None:
        """Everything for tick k (the plan just published and the events drained since the last)."""
        if not self.rec:
            return
        rr = self._rr
        t = k * self.core.dt
        set_time(self.rec, k, t)
        for e in events:
            self.rec.log("events", rr.TextLog(e.text, level=_LEVELS.get(e.level, "INFO")))
        for pt in plan.targets:
            key = tuple(round(p, 6) for p in pt.belief)
            if self._last_belief.get(pt.id) != key:
                self._last_belief[pt.id] = key
                self.rec.log(f"coordinator/beliefs/{pt.id}", rr.BarChart(np.asarray(pt.belief)))
                self._add(f"coordinator/entropy/{pt.id}", k, t, pt.entropy)
                self._add(f"coordinator/value/{pt.id}", k, t, pt.value)
        assign_key = tuple(sorted((r, tuple(ts)) for r, ts in plan.assignments.items()))
        if assign_key != self._last_assign or k - self._last_lines_k >= self.lines_every:
            self._last_assign = assign_key
            self._last_lines_k = k
            self._log_lines(plan)
        self._add("metrics/classified", k, t, plan.classified)
        self._add("metrics/classified_per_metre", k, t, self.core.classified_per_metre())
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self.flush()

    def _log_lines(self, plan: Plan) -> None:
        rr = self._rr
        polys = {pt.id: geo.centroid(np.asarray(pt.polygon, dtype=float)) for pt in plan.targets}
        strips, labels = [], []
        for r, ts in sorted(plan.assignments.items()):
            pos = self.core.position(r)
            if pos is None:
                continue
            for j in ts:
                if j in polys:
                    strips.append([list(pos), polys[j].tolist()])
                    labels.append(f"{r}→{j}")
        if strips:
            self.rec.log("coordinator/assignments", rr.LineStrips2D(strips, labels=labels, radii=0.08))
        else:
            self.rec.log("coordinator/assignments", rr.Clear(recursive=False))

    def flush(self) -> None:
        """Send the buffered series with send_columns."""
        self._since_flush = 0
        if not self.rec:
            self._series.clear()
            return
        rr = self._rr
        for path, rows in self._series.items():
            if not rows:
                continue
            ks = np.array([r[0] for r in rows], dtype=np.int64)
            ts = np.array([r[1] for r in rows], dtype=np.float64)
            vs = np.array([r[2] for r in rows], dtype=np.float64)
            try:
                self.rec.send_columns(path, indexes=[rr.TimeColumn(TICK, sequence=ks),
                                                     rr.TimeColumn(SIM_TIME, duration=ts)],
                                      columns=rr.Scalars.columns(scalars=vs))
            except Exception as exc:  # the viewer must never take the coordinator down
                log.warning("send_columns %s failed: %s", path, exc)
        self._series.clear()

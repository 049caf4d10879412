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

Cheap on the lockstep critical path: the series and the bar charts are buffered (a bar chart row per
belief change, as before) and sent with ``send_columns`` every ``flush_every`` ticks and at close (the
recorder builds the bar charts' tensor column as one Arrow array, ``runtime.capture.tensor_rows``: a
``BarChart`` per row costs 0.3–0.4 ms, its first one over 50 ms); ``classified_per_metre`` is
computed at the flush from the buffered counts and distances; the events and the assignment lines
are buffered likewise (a row each, as before); the time is set only for a ``Clear`` of the
assignment lines, the one call left to ``rec.log``. With a disabled recording (falsy ``rec``)
every call returns at once.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from typing import Any

import numpy as np
import numpy.typing as npt

from coordinator.core import Coordinator, Event
from runtime import geometry as geo
from runtime.capture import RR
from runtime.messages import Plan
from runtime.recording import SIM_TIME, TICK, set_time

log = logging.getLogger("hysense.coordinator.viz")

_LEVELS = {"info": "INFO", "warn": "WARN", "debug": "DEBUG"}


class CoordViz:
    def __init__(self, rec: Any, core: Coordinator, flush_every: int = 50, lines_every: int = 10):
        self.rec = rec
        self.core = core
        self.flush_every = max(1, flush_every)
        self.lines_every = max(1, lines_every)
        self._series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
        self._beliefs: dict[int, list[tuple[int, float, tuple[float, ...]]]] = defaultdict(list)
        self._metrics: list[tuple[int, float, int, float]] = []  # (k, t, classified, distance so far)
        self._events: list[tuple[int, float, str, str]] = []  # (k, t, text, level)
        self._lines: list[tuple[int, float, list[list[list[float]]], list[str]]] = []  # (k, t, strips, labels)
        self._last_belief: dict[int, tuple[float, ...]] = {}
        self._last_entry: dict[int, object] = {}
        self._last_assign: object = None
        self._last_lines_k = -(10**9)
        self._since_flush = 0
        self._rr: Any = getattr(rec, "rr", RR)  # the stream's archetypes (captured: runtime/capture.py)
        if rec:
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
        t = k * self.core.dt
        for e in events:
            self._events.append((k, t, e.text, _LEVELS.get(e.level, "INFO")))
        last = self._last_belief
        seen = self._last_entry
        for pt in plan.targets:
            if seen.get(pt.id) is pt:  # the coordinator reuses an unchanged target's entry: nothing new
                continue
            seen[pt.id] = pt
            key = tuple(round(p, 6) for p in pt.belief)
            if last.get(pt.id) != key:
                last[pt.id] = key
                self._beliefs[pt.id].append((k, t, tuple(pt.belief)))
                self._add(f"coordinator/entropy/{pt.id}", k, t, pt.entropy)
                self._add(f"coordinator/value/{pt.id}", k, t, pt.value)
        assign_key = tuple(sorted((r, tuple(ts)) for r, ts in plan.assignments.items()))
        if assign_key != self._last_assign or k - self._last_lines_k >= self.lines_every:
            self._last_assign = assign_key
            self._last_lines_k = k
            self._log_lines(k, t, plan)
        self._metrics.append((k, t, int(plan.classified), self.core.total_distance()))
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self.flush()

    def _log_lines(self, k: int, t: float, plan: Plan) -> None:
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
            self._lines.append((k, t, strips, labels))
        else:  # a Clear row: logged now, after the lines buffered before it
            self._send_lines()
            set_time(self.rec, k, t)
            self.rec.log("coordinator/assignments", self._rr.Clear(recursive=False))

    def _send_lines(self) -> None:
        """The buffered assignment lines, one row per logging tick as ``LineStrips2D(strips, labels=labels,
        radii=0.08)`` would give (strips and labels per row, one radius per row)."""
        if not self._lines:
            return
        rr = self._rr
        rows, self._lines = self._lines, []
        ks = np.array([r[0] for r in rows], dtype=np.int64)
        ts = np.array([r[1] for r in rows], dtype=np.float64)
        lengths = [len(r[2]) for r in rows]
        strips = [np.asarray(s, dtype=np.float32) for r in rows for s in r[2]]
        cols = [rr.LineStrips2D.columns(strips=strips, labels=[lb for r in rows for lb in r[3]]).partition(lengths),
                rr.LineStrips2D.columns(radii=np.full(len(rows), 0.08, dtype=np.float32))]  # flattened on rendering
        self._send("coordinator/assignments", ks, ts, cols)

    def flush(self) -> None:
        """Send the buffered series and bar charts with send_columns."""
        self._since_flush = 0
        if not self.rec:
            self._series.clear()
            self._beliefs.clear()
            self._metrics.clear()
            self._events.clear()
            self._lines.clear()
            return
        rr = self._rr
        self._send_lines()
        if self._events:
            ev, self._events = self._events, []
            self._send("events", np.array([e[0] for e in ev], dtype=np.int64), np.array([e[1] for e in ev]),
                       rr.TextLog.columns(text=[e[2] for e in ev], level=[e[3] for e in ev]))
        if self._metrics:
            m = np.array(self._metrics, dtype=np.float64)
            ks, ts, n, d = m[:, 0].astype(np.int64), m[:, 1], m[:, 2], m[:, 3]
            per_metre = np.divide(n, d, out=np.zeros_like(n), where=d > 0)  # as Coordinator.classified_per_metre
            self._send("metrics/classified", ks, ts, rr.Scalars.columns(scalars=n))
            self._send("metrics/classified_per_metre", ks, ts, rr.Scalars.columns(scalars=per_metre))
            self._metrics.clear()
        for path, rows in self._series.items():
            if not rows:
                continue
            ks = np.array([r[0] for r in rows], dtype=np.int64)
            ts = np.array([r[1] for r in rows], dtype=np.float64)
            vs = np.array([r[2] for r in rows], dtype=np.float64)
            self._send(path, ks, ts, rr.Scalars.columns(scalars=vs))
        self._series.clear()
        for j, brows in self._beliefs.items():
            if not brows:
                continue
            ks = np.array([r[0] for r in brows], dtype=np.int64)
            ts = np.array([r[1] for r in brows], dtype=np.float64)
            self._send(f"coordinator/beliefs/{j}", ks, ts, [rr.hs("bar_chart_column")([list(r[2]) for r in brows])])
        self._beliefs.clear()

    def _send(self, path: str, ks: npt.NDArray[np.int64], ts: npt.NDArray[np.float64], columns: Any) -> None:
        rr = self._rr
        try:
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TICK, sequence=ks),
                                                 rr.TimeColumn(SIM_TIME, duration=ts)], columns=columns)
        except Exception as exc:  # the viewer must never take the coordinator down
            log.warning("send_columns %s failed: %s", path, exc)

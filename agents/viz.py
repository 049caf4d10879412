"""Rerun logging of one agent (entity paths ``robots/{id}/…``, docs/INTERNALS.md).

- ``robots/{id}/tree``: the predicted paths from the root to every feasible milestone (on tree updates);
- ``robots/{id}/milestones``: every sampled milestone, labelled with its R (−inf: infeasible), coloured
  feasible/infeasible (on tree updates);
- ``robots/{id}/path``: the committed path, coloured by mode (on tree updates);
- ``robots/{id}/trajectory``: the robot's trajectory so far (every 4·``every`` ticks, decimated);
- ``robots/{id}/mode``: the mode as text (TextLog, on change, with the events) and
  ``robots/{id}/position`` as a point in the mode's colour (every ``every`` ticks).

Logging is cheap by construction: nothing per tick except on a tree update or every few ticks. The
trajectory is kept in a float32 array (a list of tuples converts several times slower), the positions
are buffered and sent with ``send_columns`` together with each trajectory (and at :meth:`flush`), and
the time is set only on the ticks that call ``rec.log`` (pass ``k`` and ``t`` to :meth:`tick`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from agents.automaton import EXPLOIT, EXPLORE, IDLE, Decision
from agents.tree import Expansion, LocalTree
from runtime.capture import RR
from runtime.recording import SIM_TIME, TICK, set_time

log = logging.getLogger("hysense.agent.viz")

MODE_COLOURS = {EXPLORE: (60, 140, 255), EXPLOIT: (255, 120, 30), IDLE: (150, 150, 150), "avoid": (230, 40, 200)}
MAX_TRAJ = 1000


class AgentViz:
    def __init__(self, rec: Any, robot: int, every: int = 5):
        self.rec = rec
        self.base = f"robots/{robot}"
        self.every = max(1, every)
        self._traj = np.empty((2 * MAX_TRAJ + 1, 2), dtype=np.float32)
        self._n = 0
        self._last_mode: str | None = None
        self._ticks = 0
        self.calls = 0
        self._pos: list[tuple[int, float, float, float, tuple[int, int, int]]] = []  # (k, t, x, y, colour)
        self._timed: tuple[int, float] | None = None
        self.rr = getattr(rec, "rr", RR)  # the stream's archetypes (captured: runtime/capture.py)

    @property
    def traj(self) -> np.ndarray:
        """The trajectory so far (decimated by 2 whenever it exceeds 2·MAX_TRAJ points), (n, 2) float32."""
        return self._traj[:self._n]

    def _time(self, k: int | None, t: float | None) -> None:
        if k is not None and t is not None and self._timed != (k, t):
            set_time(self.rec, k, t)
            self._timed = (k, t)

    def tick(self, pose: tuple[float, float, float], dec: Decision, tree: LocalTree,
             exp: Expansion | None, k: int | None = None, t: float | None = None) -> None:
        """Record what this tick changed (cheap unless the tree updated). With ``k`` and ``t`` the
        recording's time is set here, on the ticks that log only; without, the caller set it."""
        self._ticks += 1
        x, y = float(pose[0]), float(pose[1])
        self._traj[self._n] = (x, y)
        self._n += 1
        if self._n > 2 * MAX_TRAJ:
            kept = self._traj[:self._n:2].copy()
            self._n = len(kept)
            self._traj[:self._n] = kept
        if not self.rec:
            return
        rr = self.rr
        shown = "avoid" if dec.avoiding else dec.mode
        colour = MODE_COLOURS.get(shown, (200, 200, 200))
        if shown != self._last_mode or dec.events:
            text = shown if not dec.events else f"{shown}: {'; '.join(dec.events)}"
            self._time(k, t)
            self.rec.log(f"{self.base}/mode", rr.TextLog(text, level="INFO"))
            self.calls += 1
            self._last_mode = shown
        if dec.tree_updated and exp is not None:
            self._time(k, t)
            self._log_tree(tree, exp, colour)
        if self._ticks % self.every == 0:
            if k is None or t is None:  # no time given: log now, at the caller's time
                self.rec.log(f"{self.base}/position", rr.Points2D([(x, y)], colors=[colour], radii=[0.35]))
            else:
                self._pos.append((k, t, x, y, colour))
            self.calls += 1
        if self._ticks % (4 * self.every) == 0:
            self._time(k, t)
            self.rec.log(f"{self.base}/trajectory", rr.LineStrips2D([self.traj], colors=[(90, 90, 90)], radii=[0.05]))
            self.calls += 1
            self.flush()

    def flush(self) -> None:
        """Send the buffered positions (one row per position tick, as a ``rec.log`` each would)."""
        if not self._pos or not self.rec:
            self._pos.clear()
            return
        rr = self.rr
        pos = self._pos
        ks = np.array([p[0] for p in pos], dtype=np.int64)
        ts = np.array([p[1] for p in pos], dtype=np.float64)
        xy = np.array([(p[2], p[3]) for p in pos], dtype=np.float32)
        cols = np.array([p[4] for p in pos], dtype=np.uint8)
        self._pos = []
        try:
            self.rec.send_columns(f"{self.base}/position",
                                  indexes=[rr.TimeColumn(TICK, sequence=ks), rr.TimeColumn(SIM_TIME, duration=ts)],
                                  columns=rr.Points2D.columns(positions=xy, colors=cols,
                                                              radii=np.full(len(pos), 0.35, dtype=np.float32)))
        except Exception as exc:  # the viewer must never take the agent down
            log.warning("send_columns position failed: %s", exc)

    def _log_tree(self, tree: LocalTree, exp: Expansion, colour: tuple[int, int, int]) -> None:
        rr = self.rr
        ms = exp.milestones
        if len(ms):
            labels = [f"{v:.3g}" for v in exp.value]
            cols = np.where(exp.feasible[:, None], np.array([40, 200, 80]), np.array([200, 60, 60]))
            self.rec.log(f"{self.base}/milestones", rr.Points2D(ms.xy, colors=cols.astype(np.uint8),
                                                                labels=labels, radii=[0.12]))
        else:
            self.rec.log(f"{self.base}/milestones", rr.Clear(recursive=False))
        strips = [n.path[:, :2] for n in tree.nodes[1:] if len(n.path) >= 2]
        if strips:
            self.rec.log(f"{self.base}/tree", rr.LineStrips2D(strips, colors=[(120, 120, 120)], radii=[0.03]))
        else:
            self.rec.log(f"{self.base}/tree", rr.Clear(recursive=False))
        p = tree.committed_path
        if p is not None and len(p) >= 2:
            self.rec.log(f"{self.base}/path", rr.LineStrips2D([p[:, :2]], colors=[colour], radii=[0.08]))
        else:
            self.rec.log(f"{self.base}/path", rr.Clear(recursive=False))
        self.calls += 3

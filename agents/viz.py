"""Rerun logging of one agent (entity paths ``robots/{id}/…``, docs/INTERNALS.md).

- ``robots/{id}/tree``: the predicted paths from the root to every feasible milestone (on tree updates);
- ``robots/{id}/milestones``: every sampled milestone, labelled with its R (−inf: infeasible), coloured
  feasible/infeasible (on tree updates);
- ``robots/{id}/path``: the committed path, coloured by mode (on tree updates);
- ``robots/{id}/trajectory``: the robot's trajectory so far (every 4·``every`` ticks, decimated);
- ``robots/{id}/mode``: the mode as text (TextLog, on change, with the events) and
  ``robots/{id}/position`` as a point in the mode's colour (every ``every`` ticks).

Logging is cheap by construction: nothing per tick except on a tree update or every few ticks.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.automaton import EXPLOIT, EXPLORE, IDLE, Decision
from agents.tree import Expansion, LocalTree

MODE_COLOURS = {EXPLORE: (60, 140, 255), EXPLOIT: (255, 120, 30), IDLE: (150, 150, 150), "avoid": (230, 40, 200)}
MAX_TRAJ = 1000


class AgentViz:
    def __init__(self, rec: Any, robot: int, every: int = 5):
        self.rec = rec
        self.base = f"robots/{robot}"
        self.every = max(1, every)
        self.traj: list[tuple[float, float]] = []
        self._last_mode: str | None = None
        self._ticks = 0
        self.calls = 0
        if rec:
            import rerun as rr

            self.rr = rr

    def tick(self, pose: tuple[float, float, float], dec: Decision, tree: LocalTree,
             exp: Expansion | None) -> None:
        """Record what this tick changed (cheap unless the tree updated)."""
        self._ticks += 1
        self.traj.append((float(pose[0]), float(pose[1])))
        if len(self.traj) > 2 * MAX_TRAJ:
            self.traj = self.traj[::2]
        if not self.rec:
            return
        rr = self.rr
        shown = "avoid" if dec.avoiding else dec.mode
        colour = MODE_COLOURS.get(shown, (200, 200, 200))
        if shown != self._last_mode or dec.events:
            text = shown if not dec.events else f"{shown}: {'; '.join(dec.events)}"
            self.rec.log(f"{self.base}/mode", rr.TextLog(text, level="INFO"))
            self.calls += 1
            self._last_mode = shown
        if dec.tree_updated and exp is not None:
            self._log_tree(tree, exp, colour)
        if self._ticks % self.every == 0:
            self.rec.log(f"{self.base}/position", rr.Points2D([pose[:2]], colors=[colour], radii=[0.35]))
            self.calls += 1
        if self._ticks % (4 * self.every) == 0:
            self.rec.log(f"{self.base}/trajectory", rr.LineStrips2D([self.traj], colors=[(90, 90, 90)], radii=[0.05]))
            self.calls += 1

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

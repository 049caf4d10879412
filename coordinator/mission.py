"""The mission's end and its record: the stopping rules, and the curve of the beliefs' changes that the
launcher joins with the truth into the score curve (launch/score.py). Pure: no bus.

Stopping rules (``mission.stop``):

- ``"measured"``, the paper's (§IV-A): ``coordinator.goal`` targets have had an accurate reading;
- ``"classified"``, ours: that many have max_x b(x) ≥ τ;
- ``"budget"``, ours: the team's distance (the robots' reported odometry, summed) reached
  ``mission.budget``, or t reached ``mission.budget_time`` (reason ``"budget"``); or, when every target
  was known a priori, every one has max_x b(x) ≥ τ (reason ``"goal"``: the coordinator cannot tell right
  from wrong, max b ≥ τ is all it sees of "every target confirmed"; with targets still to be found only
  the budget ends the mission);

and under every rule the time limit (reason ``"time_limit"``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Literal

import numpy as np

from hysense.coordinator import info
from hysense.coordinator.registry import TargetRecord
from hysense.runtime.messages import CurveChange, CurveRow
from hysense.runtime.sections import MissionCfg

TIME_EPS = 1e-9  # s: t = k·dt counts as reaching a limit within float rounding
StopReason = Literal["goal", "budget", "time_limit"]  # why stop_reason ends a mission (Done's reason)


@dataclasses.dataclass(frozen=True)
class Progress:
    """What the stopping rules look at, at tick k."""

    t: float  # s, k·dt
    distance: float  # m, the team's
    classified: int
    measured: int
    targets: int  # known to the coordinator
    all_known: bool  # every target was known a priori


def stop_reason(mission: MissionCfg, goal: int, time_limit: float, p: Progress) -> StopReason | None:
    """Why the mission ends now (module doc), or None. Returns ``"goal"``, ``"budget"`` or ``"time_limit"``."""
    if mission.stop == "budget":
        if p.all_known and p.targets and p.classified >= p.targets:
            return "goal"
        if mission.budget is not None and p.distance >= mission.budget:
            return "budget"
        if mission.budget_time is not None and p.t >= mission.budget_time - TIME_EPS:
            return "budget"
    elif (p.measured if mission.stop == "measured" else p.classified) >= goal:
        return "goal"
    if p.t >= time_limit - TIME_EPS:
        return "time_limit"
    return None


class CurveLog:
    """The rows of ``CoordState.curve``: at each tick at which some belief changed, each changed
    target's MAP class, max b and entropy (bits) with the team's distance; the first row lists every
    target known then, and the mission's end has a row (:meth:`row` with ``end``). A change after the
    end (a measurement of the mission that arrived late) is a row at the end's tick and distance."""

    def __init__(self) -> None:
        self.rows: list[CurveRow] = []
        self._key: dict[int, tuple[int, float]] = {}  # target → (readings fused, max b) last noted
        self._dirty: set[int] | None = None  # targets fused into since the last row (None: all, at first)
        self._end: tuple[int, float] | None = None  # (k, distance) of the mission's end

    def fused(self, targets: Iterable[int]) -> None:
        """Targets a fusion changed (before the first row every target is looked at anyway)."""
        if self._dirty is not None:
            self._dirty.update(targets)

    def row(self, k: int, targets: Mapping[int, TargetRecord], distance: float, end: bool = False) -> None:
        """Note tick k (``end``: the mission ends at k, a row even when nothing changed)."""
        dirty, self._dirty = self._dirty, set()
        changes = []
        for j in sorted(targets if dirty is None else dirty):
            bel = targets[j].belief
            key = (bel.n, bel.top)
            if self._key.get(j) == key:
                continue
            self._key[j] = key
            b = bel.belief
            changes.append(CurveChange(target=int(j), map_class=int(np.argmax(b)), top=float(bel.top),
                                       entropy=float(info.entropy(b))))
        if self._end is not None:  # after the end: a late change of the mission, at the end
            k, distance = self._end
        elif end:
            self._end = (k, distance)
        last = self.rows[-1] if self.rows else None
        if not changes and (not end or (last is not None and last.k == k)):
            return
        self.rows.append(CurveRow(k=int(k), distance=float(distance), changes=changes))

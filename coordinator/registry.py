"""The target registry and the team's known map: what the coordinator knows, rebuilt from agents' logs.

Targets come from the public scenario (known a priori: ``Scenario.public().targets``) and from
detections (``Report.new_targets``, ``AgentLog.targets``). Each target moves through

    undetected → detected → measured → classified

- undetected: known a priori, no sensor has seen it yet;
- detected: a wide FOV has seen it (a detection, or a wide measurement of it);
- measured: at least one accurate measurement fused;
- classified: max_x b(x) ≥ τ.

Measurements of a target whose geometry is not known yet (its detection was lost on the way, or is
still to come) are fused at once: fusion needs no geometry, so no measurement ever waits or gets lost.
Such a target is registered with unknown geometry; it counts for the classification goal as soon as its
belief says so, but it cannot be assigned (no place to go) and is not listed in plans until its polygon
arrives (with the detection, or from the agent's log on the next repair or recovery).

Obstacles: the prior ones and every detection, keyed by id. The map version is the number of obstacles
known: it grows with every new obstacle, and a coordinator that restarts and rebuilds the same map from
the agents' logs ends at the same version (agents can compare versions across coordinator restarts).

Pure: numpy only.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Iterable, Mapping

import numpy as np

from hysense.coordinator.fusion import MeasId, TargetBelief, fuse_all, max_belief_difference, measurement_problem
from hysense.runtime.messages import Measurement, ObstacleInfo, TargetInfo
from hysense.runtime.prior import PriorKnowledge
from hysense.runtime.scenario import Scenario
from hysense.runtime.sensor_model import SensorModel


class TargetStatus(enum.StrEnum):
    UNDETECTED = "undetected"
    DETECTED = "detected"
    MEASURED = "measured"
    CLASSIFIED = "classified"


@dataclasses.dataclass
class TargetRecord:
    id: int
    belief: TargetBelief
    polygon: np.ndarray | None = None  # (n, 2) CCW; None while only measurements name the target
    z_range: tuple[float, float] | None = None
    prior_known: bool = False
    detected: bool = False
    classified_at: int | None = None  # tick k at which max b first reached τ

    @property
    def has_geometry(self) -> bool:
        return self.polygon is not None

    @property
    def shape(self) -> np.ndarray:
        """The polygon of a target with geometry (every one of ``candidates``, ``with_geometry``)."""
        if self.polygon is None:
            raise ValueError(f"target {self.id} has no geometry yet")
        return self.polygon


def status_of(rec: TargetRecord, tau: float) -> TargetStatus:
    """The target's state in undetected → detected → measured → classified."""
    if rec.belief.top >= tau:
        return TargetStatus.CLASSIFIED
    if rec.belief.n_accurate > 0:
        return TargetStatus.MEASURED
    if rec.detected or rec.belief.n_wide > 0:
        return TargetStatus.DETECTED
    return TargetStatus.UNDETECTED


@dataclasses.dataclass(frozen=True)
class AddResult:
    """What one batch (a report or a log) changed."""

    new_targets: tuple[int, ...] = ()  # geometry newly known
    detected: tuple[int, ...] = ()  # state moved to detected (first sighting)
    new_obstacles: tuple[int, ...] = ()
    fused: tuple[MeasId, ...] = ()  # measurement ids fused for the first time
    newly_classified: tuple[int, ...] = ()
    rejected: int = 0  # measurements invalid for the sensor model

    @property
    def changed(self) -> bool:
        return bool(self.new_targets or self.detected or self.new_obstacles or self.fused)


class Registry:
    """Targets, beliefs and the known map. ``add_*`` are idempotent: the same input twice is a no-op."""

    def __init__(self, model: SensorModel, tau: float, targets: Iterable[TargetInfo] = (),
                 obstacles: Iterable[ObstacleInfo] = (), knowledge: Mapping[int, PriorKnowledge] | None = None):
        self.model = model
        self.tau = tau
        self.knowledge = dict(knowledge or {})  # target → its prior knowledge; others start at the model's prior
        self.targets: dict[int, TargetRecord] = {}
        self.obstacles: dict[int, ObstacleInfo] = {}
        self.measurements: dict[MeasId, Measurement] = {}  # every fused measurement, by id
        self.rejected = 0
        for t in targets:
            rec = self._record(t.id)
            rec.polygon = np.asarray(t.polygon, dtype=float)
            rec.z_range = (float(t.z_range[0]), float(t.z_range[1]))
            rec.prior_known = True
        for o in obstacles:
            self.obstacles[o.id] = o

    @classmethod
    def from_scenario(cls, scenario: Scenario, model: SensorModel | None = None) -> Registry:
        """Registry of the scenario's public view: the prior targets and obstacles."""
        pub = scenario if scenario.public_view else scenario.public()
        m = model if model is not None else SensorModel.from_cfg(pub.sensor_model)
        targets = [TargetInfo(t.id, list(t.polygon), t.z_range) for t in pub.targets]
        obstacles = [ObstacleInfo(o.id, list(o.polygon)) for o in pub.obstacles]
        knowledge = {t.id: PriorKnowledge.of(t) for t in pub.targets}
        return cls(m, pub.coordinator.tau, targets, obstacles, knowledge)

    def start_belief(self, tid: int) -> TargetBelief:
        """Target ``tid``'s belief before any robot measured it: its prior knowledge, if any."""
        k = self.knowledge.get(tid)
        if k is None:
            return TargetBelief.from_prior(self.model.prior)
        prior = np.asarray(k.prior, dtype=float) if k.prior is not None else self.model.prior
        return TargetBelief.from_prior(prior, tuple(k.survey), k.condition, self.model)

    # ------------------------------------------------------------------ updates

    def _record(self, tid: int) -> TargetRecord:
        rec = self.targets.get(tid)
        if rec is None:
            rec = self.targets[tid] = TargetRecord(tid, self.start_belief(tid))
        return rec

    def add(self, targets: Iterable[TargetInfo] = (), obstacles: Iterable[ObstacleInfo] = (),
            measurements: Iterable[Measurement] = (), k: int = 0, detections: bool = True) -> AddResult:
        """Merge detections, obstacles and measurements (a report's or a log's), at tick k.

        ``detections``: the targets given were seen by a sensor (reports, logs) rather than known a
        priori."""
        new_t: list[int] = []
        det: list[int] = []
        new_o: list[int] = []
        fused: list[MeasId] = []
        classified_before = {j for j, r in self.targets.items() if r.classified_at is not None}
        rejected = 0
        for t in targets:
            rec = self._record(t.id)
            if rec.polygon is None:
                rec.polygon = np.asarray(t.polygon, dtype=float)
                rec.z_range = (float(t.z_range[0]), float(t.z_range[1]))
                new_t.append(t.id)
            if detections and not rec.detected:
                rec.detected = True
                det.append(t.id)
        for o in obstacles:
            if o.id not in self.obstacles:
                self.obstacles[o.id] = o
                new_o.append(o.id)
        for m in measurements:
            if m.id in self.measurements:
                continue
            if measurement_problem(self.model, m) is not None:
                rejected += 1
                continue
            rec = self._record(m.target)
            was_detected = rec.detected or rec.belief.n_wide > 0
            if rec.belief.add(self.model, m):
                self.measurements[m.id] = m
                fused.append(m.id)
                if not was_detected and m.sensor == "wide" and m.target not in det:
                    det.append(m.target)
        newly: list[int] = []
        for j in sorted({self.measurements[i].target for i in fused}):
            rec = self.targets[j]
            if j not in classified_before and rec.belief.top >= self.tau:
                rec.classified_at = k
                newly.append(j)
        self.rejected += rejected
        return AddResult(tuple(new_t), tuple(det), tuple(new_o), tuple(fused), tuple(newly), rejected)

    # ------------------------------------------------------------------ queries

    def status(self, tid: int) -> TargetStatus:
        return status_of(self.targets[tid], self.tau)

    def belief(self, tid: int) -> np.ndarray:
        return self.targets[tid].belief.belief

    def beliefs(self) -> dict[int, np.ndarray]:
        return {j: r.belief.belief for j, r in self.targets.items()}

    def classified(self) -> list[int]:
        """Targets whose largest posterior is at least τ, by id."""
        return sorted(j for j, r in self.targets.items() if r.belief.top >= self.tau)

    def measured(self) -> list[int]:
        """Targets with at least one accurate measurement fused, by id (the paper's stopping count)."""
        return sorted(j for j, r in self.targets.items() if r.belief.n_accurate > 0)

    def candidates(self) -> list[int]:
        """Assignable targets: geometry known, not classified; by id."""
        return sorted(j for j, r in self.targets.items()
                      if r.has_geometry and r.belief.top < self.tau)

    def with_geometry(self) -> list[int]:
        return sorted(j for j, r in self.targets.items() if r.has_geometry)

    def detected_count(self) -> int:
        return sum(1 for j in self.targets if self.status(j) != TargetStatus.UNDETECTED)

    def fused_ids(self) -> list[MeasId]:
        return sorted(self.measurements)

    def counts(self) -> tuple[int, int]:
        """(wide, accurate) measurements fused."""
        wide = sum(1 for m in self.measurements.values() if m.sensor == "wide")
        return wide, len(self.measurements) - wide

    def refusion_error(self) -> float:
        """max |incremental − from-scratch| over every target's belief, the from-scratch beliefs being
        a fresh fusion of every measurement fused so far (targets without measurements are at the
        prior on both sides)."""
        scratch = fuse_all(self.model, self.measurements.values(), self.start_belief)
        inc = {j: r.belief.belief for j, r in self.targets.items() if r.belief.n}
        ref = {j: b.belief for j, b in scratch.items()}
        return max_belief_difference(inc, ref)

    @property
    def map_version(self) -> int:
        return len(self.obstacles)

    def obstacle_list(self) -> list[ObstacleInfo]:
        return [self.obstacles[i] for i in sorted(self.obstacles)]

"""Policy ``info-tau`` (ours): the numbers its assignment (``assign.assign_info_tau``) needs, from the
registry's beliefs and the scenario's sensors, cached per target until a reading is fused into it.

For each candidate target j:

- what is known of its λ (coordinator/visit.py (V4)): a point mass when λ is known (a priori, or from
  any robot's reading, which carries it), else p(λ | prior, survey);
- gain(j, n, w): the expected rise of its score (visit.py (V8), τ = ``coordinator.tau``, wrong_cost =
  ``mission.wrong_cost``) from n accurate and w wide readings, exact over the outcome multisets;
- per robot, the route model (V1)–(V3) of a visit with n = 1 … ``TAU_READINGS`` accurate readings: its
  wide readings and its travel from the robot's distance to the target, with r_S the middle of the
  target's reduced accurate FOV's radial range [r_near, r_far] (where the accurate sensor reads it);
- the fallback for a robot that no target's score rewards (every reachable one hopeless within three
  readings, or taken): the information of a one-reading visit (V6) per metre of its route;
- with ``coordinator.tau_secondary``, the targets nobody holds whose readings would raise their
  expected score, each to its nearest robot after that robot's own target, and the plan's V(j) for
  (17): the best expected score rise per accurate reading, max_n ΔS(n) / n. The robot's own target is
  the one the rate chose (it keeps it until an accurate reading of it is fused); the others are
  there so that (17) reads them when the route passes them, as the paper's method does with all of
  its targets.

Deterministic: pure functions of the beliefs, positions and scenario.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hysense.coordinator import assign as asg
from hysense.coordinator import visit
from hysense.coordinator.registry import Registry
from hysense.runtime import fov as fovmod
from hysense.runtime.scenario import Scenario
from hysense.runtime.sensor_model import SensorModel

TAU_READINGS = 3  # n = 1 … 3 further accurate readings of a target are considered
V_FLOOR = 0.05  # the least V(j) an assigned target gets in the agents' ordering (17)


class TauValues:
    """Cached gains and route numbers of ``info-tau`` (module docstring)."""

    def __init__(self, scenario: Scenario, model: SensorModel, reg: Registry):
        self.reg = reg
        self.model = model
        self.acc = model.table("accurate")
        self.wide = model.table("wide")
        self.tau = float(scenario.coordinator.tau)
        self.wrong_cost = float(getattr(scenario.mission, "wrong_cost", 1.0))
        self.offset = float(scenario.coordinator.tau_offset)
        self.use_wide = bool(scenario.coordinator.tau_wide)
        self.secondary = bool(scenario.coordinator.tau_secondary)
        w, a = scenario.wide, scenario.accurate
        self.acc_cfg = a
        self.route = visit.VisitModel.of(w.range, w.interval, w.min_baseline, a.interval, a.min_baseline,
                                         scenario.robots.v_max, reach=0.0)
        self._reach: dict[tuple[float, float] | None, float] = {}
        self._lam: dict[int, tuple[int, tuple[np.ndarray, np.ndarray]]] = {}
        self._gain: dict[tuple[int, int, int, int], float] = {}

    def reach(self, tid: int) -> float:
        """r_S of target ``tid``: the middle of its reduced FOV's radial range (m)."""
        z = self.reg.targets[tid].z_range
        r = self._reach.get(z)
        if r is None:
            rf = fovmod.reduced_fov(self.acc_cfg, z) if z is not None else None
            r = self._reach[z] = 0.0 if rf is None or rf.empty else 0.5 * (rf.r_near + rf.r_far)
        return r

    def lam_view(self, tid: int) -> tuple[np.ndarray, np.ndarray]:
        """(V4) for target ``tid``: p(λ | ·) and b_λ."""
        b = self.reg.targets[tid].belief
        hit = self._lam.get(tid)
        if hit is not None and hit[0] == b.n:
            return hit[1]
        if b.condition is not None:
            view = visit.known_condition(b.belief, b.condition, self.model.n_conditions)
        else:
            prior = b.prior if b.prior is not None else self.model.prior
            view = visit.condition_posterior(prior, self.wide, b.survey, self.model.cond_prior)
        self._lam[tid] = (b.n, view)
        return view

    def gain(self, tid: int, n: int, w: int) -> float:
        """(V8) of n accurate and w wide readings of target ``tid`` (w capped at the route model's cap)."""
        if n <= 0 and w <= 0:
            return 0.0
        w = min(w, self.route.max_wide) if self.use_wide else 0
        bn = self.reg.targets[tid].belief.n
        key = (tid, bn, n, w)
        g = self._gain.get(key)
        if g is None:
            p, bl = self.lam_view(tid)
            g = self._gain[key] = visit.score_gain(p, bl, self.acc, self.wide, n, w, self.tau, self.wrong_cost)
        return g

    def prune(self) -> None:
        """Forget gains of beliefs that have moved on (keys with an old reading count)."""
        now = {tid: rec.belief.n for tid, rec in self.reg.targets.items()}
        self._gain = {k: v for k, v in self._gain.items() if now.get(k[0]) == k[1]}

    def routes(self, targets: Sequence[int], dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R, T, N+1) wide readings and travel (m) of each robot's visit with n accurate readings
        ((V2), (V3); n = 0 unused)."""
        n_r, n_t = dist.shape
        wide = np.zeros((n_r, n_t, TAU_READINGS + 1), dtype=np.int64)
        travel = np.zeros((n_r, n_t, TAU_READINGS + 1))
        for j, tid in enumerate(targets):
            rm = visit.VisitModel(self.route.wide_range, self.route.wide_step, self.route.acc_step,
                                  self.reach(tid), self.route.max_wide)
            for i in range(n_r):
                for n in range(1, TAU_READINGS + 1):
                    wide[i, j, n] = rm.wide_readings(float(dist[i, j]), n) if self.use_wide else 0
                    travel[i, j, n] = rm.travel(float(dist[i, j]), n)
        return wide, travel

    def fallback(self, targets: Sequence[int], wide: np.ndarray, travel: np.ndarray) -> np.ndarray:
        """(R, T) the information of a one-reading visit (V6) per metre of its route (+ the offset)."""
        n_r, n_t = wide.shape[:2]
        out = np.zeros((n_r, n_t))
        for j, tid in enumerate(targets):
            bn = self.reg.targets[tid].belief.n
            for i in range(n_r):
                w = int(wide[i, j, 1])
                key = (tid, bn, -1, w)  # n = −1 marks (V6) in the cache of gains
                v = self._gain.get(key)
                if v is None:
                    p, bl = self.lam_view(tid)
                    v = self._gain[key] = visit.visit_information(p, bl, self.acc, self.wide, 1, w)
                out[i, j] = v / (travel[i, j, 1] + self.offset)
        return out

    def plan_value(self, tid: int) -> float:
        """V(j) the agents use in (17) under info-tau: the best expected score rise per accurate reading,
        max_n ΔS(n, 0) / n over n = 1 … TAU_READINGS (at least ``V_FLOOR``, so that an assigned target
        still pulls its robot)."""
        return max(V_FLOOR, max(self.gain(tid, n, 0) / n for n in range(1, TAU_READINGS + 1)))

    def secondaries(self, out: asg.Assignment, robots: Sequence[int], targets: Sequence[int],
                    dist: np.ndarray) -> asg.Assignment:
        """With ``coordinator.tau_secondary``: every candidate nobody holds whose readings would raise its
        expected score (ΔS > 0 for some n ≤ TAU_READINGS, accurate readings alone) goes, after the
        robot's own target, to its nearest robot (the paper's rule), so that the agent's ordering (17)
        reads it when its route passes by."""
        if not self.secondary or not robots:
            return out
        d = np.asarray(dist, dtype=float).reshape(len(robots), len(targets))
        held = {t for ts in out.values() for t in ts}
        extra: dict[int, list[tuple[float, int]]] = {r: [] for r in robots}
        for j, tid in enumerate(targets):
            if tid in held or self.plan_value(tid) <= V_FLOOR:
                continue
            i = min((float(d[r, j]), robots[r], r) for r in range(len(robots)))[2]
            extra[robots[i]].append((float(d[i, j]), int(tid)))
        return {r: list(out.get(r, [])) + [t for _, t in sorted(extra[r])] for r in robots}

    def assign(self, robots: Sequence[int], targets: Sequence[int], dist: np.ndarray) -> asg.Assignment:
        """``assign.assign_info_tau`` over these robots and targets (``dist``: (R, T) m)."""
        self.prune()
        d = np.asarray(dist, dtype=float).reshape(len(robots), len(targets))
        wide, travel = self.routes(targets, d)
        return asg.assign_info_tau(robots, targets, lambda j, n, w: self.gain(targets[j], n, w), wide, travel,
                                   self.offset, lambda: self.fallback(targets, wide, travel))

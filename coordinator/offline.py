"""An offline mission model to compare assignment rules: the real :class:`Coordinator`, toy robots.

Not the product's simulator (that is the world process with pymunk): a deliberately simple stand-in
with the same sensor model, so that assignment rules and policies can be compared on many seeds in
seconds, without processes. What is modelled:

- robots are points moving at ``robots.v_max`` straight toward the nearest point of the nearest
  target assigned to them, stopping ``standoff`` metres short of it; a robot with nothing assigned
  explores toward random waypoints (seeded); obstacles are ignored (no collisions, no detours), so
  distances are Euclidean, as the coordinator's own are;
- a robot faces where it moves (and, standing at a target, the target); a target whose centroid is
  within ``sensors.accurate.half_angle`` of the heading and whose polygon is within ``accurate_reach``
  yields an accurate measurement at most once per ``sensors.accurate.interval`` per (robot, target);
  one within ``sensors.wide.fov``/2 and ``sensors.wide.range`` a wide one at most once per
  ``sensors.wide.interval`` (no occlusion); z ~ p(z | x_true, λ_j, sensor) (1), λ_j drawn once per
  target from p(λ); a target not known a priori becomes known (a detection) on its first wide sighting;
- the coordinator gets one ``Report`` per robot per step and plans every step; the mission ends at its
  ``Done`` (goal or time limit);
- scoring as the launcher does (``runtime.prior.w_count``): W = targets whose unique MAP class is the
  true class (with ``mission.stop = "classified"`` also max b ≥ τ), W0 the same over the starting
  beliefs, η = (W1 − W0) / D with D the group's total distance (30).

Pure: numpy only.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

import numpy as np

from hysense.coordinator.core import Coordinator
from hysense.runtime import geometry as geo
from hysense.runtime.cfgparse import ScenarioError, coerce
from hysense.runtime.messages import Measurement, Report, TargetInfo
from hysense.runtime.prior import w_count
from hysense.runtime.scenario import Scenario
from hysense.runtime.sections import CoordinatorCfg, MissionCfg
from hysense.runtime.sensor_model import SensorModel


@dataclasses.dataclass(frozen=True)
class OfflineResult:
    seed: int
    policy: str
    assignment: str
    reason: str
    t: float
    distance: float
    classified: int
    correct: int
    wrong: int
    measurements_accurate: int
    w0: int = 0

    @property
    def eta(self) -> float:
        """(30): (W1 − W0) / D, W1 = ``correct``."""
        return (self.correct - self.w0) / self.distance if self.distance > 0 else 0.0


def configure(scenario: Scenario, policy: str | None = None, assignment: str | None = None,
              **coordinator: float | int) -> Scenario:
    """The scenario with mission.policy, coordinator.assignment and other coordinator keys replaced,
    each value checked as a scenario file's would be (a ScenarioError names a bad one)."""
    keys: dict[str, object] = {**coordinator, **({} if assignment is None else {"assignment": assignment})}
    coord = dataclasses.replace(scenario.coordinator, **{k: _checked(CoordinatorCfg, k, v) for k, v in keys.items()})
    mission = scenario.mission if policy is None else \
        dataclasses.replace(scenario.mission, policy=_checked(MissionCfg, "policy", policy))
    return dataclasses.replace(scenario, coordinator=coord, mission=mission)


def _checked(cls: type, key: str, value: object) -> Any:
    section = {CoordinatorCfg: "coordinator", MissionCfg: "mission"}[cls]
    hints = typing.get_type_hints(cls)
    if key not in hints:
        raise ScenarioError("configure", f"{section}.{key}", "no such key")
    return coerce(hints[key], value, "configure", f"{section}.{key}")


def simulate(scenario: Scenario, dt: float = 0.5, standoff: float = 2.0, accurate_reach: float = 4.0,
             seed_offset: int = 0) -> OfflineResult:
    """Run one mission of ``scenario`` (the full one, with true classes) in the offline model."""
    if scenario.public_view:
        raise ValueError("simulate needs the full scenario (true classes), not the public view")
    sc = dataclasses.replace(scenario, world=dataclasses.replace(scenario.world, dt=dt))
    model = SensorModel.from_cfg(sc.sensor_model)
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(0x0FF, seed_offset)))
    truth = sc.true_classes()
    cond = sc.true_conditions()  # the scenario's λ (runtime/prior.py)
    polys = {t.id: geo.as_poly(t.polygon) for t in sc.targets}
    infos = {t.id: TargetInfo(t.id, list(t.polygon), t.z_range) for t in sc.targets}
    coord = Coordinator(sc, incarnation=1)
    n = sc.robots.count
    pos = np.array([s[:2] for s in sc.starts], dtype=float)
    heading = np.array([s[2] for s in sc.starts], dtype=float)
    cents = {j: geo.centroid(p) for j, p in polys.items()}
    dist = np.zeros(n)
    seq = [0] * n
    last: dict[tuple[int, int, str], float] = {}
    intervals = {"wide": sc.wide.interval, "accurate": sc.accurate.interval}
    reach = {"wide": sc.wide.range, "accurate": accurate_reach}
    half = {"wide": sc.wide.fov / 2, "accurate": sc.accurate.half_angle}
    waypoints = [rng.uniform((0, 0), sc.world.size) for _ in range(n)]
    known = {t.id for t in sc.public().targets}
    for r in range(n):
        coord.on_robot_joined(r, 1)
    speed = sc.robots.v_max
    k = 0
    done = None
    while done is None:
        t = k * dt
        plan = coord.make_plan(k)
        # move
        for r in range(n):
            goal_pt = None
            mine = [j for j in plan.assignments.get(r, []) if j in polys]
            if mine:
                dists = [float(geo.point_polygon_distance(polys[j], pos[r][None])[0]) for j in mine]
                j = mine[int(np.argmin(dists))]
                if min(dists) > standoff:
                    near = geo.nearest_point_on_polygon(polys[j], pos[r])
                    goal_pt = near + (pos[r] - near) * (standoff / max(min(dists), 1e-9))
                else:
                    c = cents[j] - pos[r]
                    heading[r] = math.atan2(c[1], c[0])
            else:
                if np.hypot(*(waypoints[r] - pos[r])) < 1.0:
                    waypoints[r] = rng.uniform((0, 0), sc.world.size)
                goal_pt = waypoints[r]
            if goal_pt is not None:
                step = goal_pt - pos[r]
                length = float(np.hypot(*step))
                move = min(length, speed * dt)
                if length > 1e-9:
                    heading[r] = math.atan2(step[1], step[0])
                    pos[r] = pos[r] + step * (move / length)
                    dist[r] += move
        # sense and report
        for r in range(n):
            ms: list[Measurement] = []
            seen: list[TargetInfo] = []
            for j, poly in polys.items():
                d = float(geo.point_polygon_distance(poly, pos[r][None])[0])
                c = cents[j] - pos[r]
                off = abs(float(geo.wrap_angle(math.atan2(c[1], c[0]) - heading[r])))
                for sensor in ("wide", "accurate"):
                    if d > reach[sensor] or (off > half[sensor] and d > 0) or \
                            t - last.get((r, j, sensor), -math.inf) < intervals[sensor] - 1e-9:
                        continue
                    last[(r, j, sensor)] = t
                    p = model.table(sensor)[cond[j], truth[j]]
                    z = int(rng.choice(len(p), p=p))
                    ms.append(Measurement(id=(r, seq[r]), robot=r, target=j, sensor=sensor,
                                          z=z, condition=cond[j], k=k, t=t))
                    seq[r] += 1
                    if sensor == "wide" and j not in known:
                        known.add(j)
                        seen.append(infos[j])
            coord.on_report(Report(k=k, robot=r, incarnation=1, pose=(float(pos[r][0]), float(pos[r][1]), 0.0),
                                   vel=(speed, 0.0), mode="exploit" if plan.assignments.get(r) else "explore",
                                   distance=float(dist[r]), new_obstacles=[], new_targets=seen, measurements=ms))
        coord.drain_events()
        k += 1
        done = coord.done(k)
    beliefs = coord.reg.beliefs()
    tau = sc.coordinator.tau
    classified = sum(1 for b in beliefs.values() if b.max() >= tau)
    wrong = sum(1 for j, b in beliefs.items() if b.max() >= tau and int(np.argmax(b)) != truth.get(j))
    start = {t.id: coord.reg.start_belief(t.id).belief for t in sc.targets}
    w_tau = tau if sc.mission.stop == "classified" else None
    return OfflineResult(seed=sc.seed, policy=sc.mission.policy, assignment=sc.coordinator.assignment,
                         reason=done.reason, t=done.t, distance=float(dist.sum()), classified=classified,
                         correct=w_count({**start, **beliefs}, truth, w_tau), wrong=wrong,
                         measurements_accurate=coord.reg.counts()[1], w0=w_count(start, truth, w_tau))

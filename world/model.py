"""Sampling the sensor model (1), X → Z ← λ, with one random stream per (robot, sensor).

- λ (the environmental condition at a target) is the scenario's: drawn once per target from p(λ)
  by runtime/prior.py, from a stream of its own, ``SeedSequence(seed, spawn_key=(COND_KEY, target_id))``,
  unless the scenario fixes it.
- z is drawn from p(z | x, λ, sensor) for each measurement, from the stream of the measuring
  (robot, sensor): ``SeedSequence(seed, spawn_key=(STREAM_KEY, robot, sensor_index))`` — i.e.
  spawned from ``SeedSequence(seed)`` by robot index, so adding robots or targets leaves every
  other stream unchanged, and no result depends on the order robots are processed in.
- At most one measurement per (robot, target, sensor) per measurement interval of sim time; and, for
  a sensor with a viewpoint rule (``sensors.accurate.min_baseline``, ``sensors.wide.min_baseline``;
  ours, not the paper's), only once the robot stands at least that far (straight line) from where it
  took its last counted reading of that target with that sensor. Readings of a static scene from the
  same place are not independent: the model (1) fuses every reading as independent evidence, so
  without the rule a robot idling near a target would classify it by repetition alone. The rule is
  per (robot, target, sensor), as the interval is: each robot's sensor is its own instrument with its
  own noise stream, and a per-robot rule keeps every outcome independent of the order in which the
  robots of one tick are processed (a team-wide "last place" would depend on it whenever two robots
  read one target in the same tick). 0 turns a rule off (the paper's behaviour).
- Measurement ids are (robot, seq); seq counts per robot for the whole run (agent restarts do not
  reset it: the world keeps counting).
"""

from __future__ import annotations

import math

import numpy as np

from hysense.runtime.messages import Measurement, Sensor
from hysense.runtime.prior import draw, draw_condition, stream
from hysense.runtime.sensor_model import SENSORS, SensorModel

STREAM_KEY = 1  # spawn-key branch of the world's (robot, sensor) streams
_EPS = 1e-9


class MeasurementModel:
    """Draws measurements on demand under the interval rule and the sensors' viewpoint rules."""

    def __init__(self, model: SensorModel, seed: int, true_classes: dict[int, int],
                 intervals: dict[str, float], conditions: dict[int, int] | None = None,
                 min_baseline: float = 0.0, wide_baseline: float = 0.0):
        self.model = model
        self.seed = int(seed)
        self.true_classes = dict(true_classes)
        self.intervals = dict(intervals)
        given = conditions or {}
        self.conditions = {tid: int(given[tid]) if tid in given else draw_condition(model.cond_prior, self.seed, tid)
                           for tid in sorted(true_classes)}
        self.min_baseline = float(min_baseline)  # the accurate sensor's viewpoint rule, m
        self.baselines = {"accurate": self.min_baseline, "wide": float(wide_baseline)}
        self._cum = {s: np.cumsum(model.table(s), axis=-1) for s in SENSORS}
        self._streams: dict[tuple[int, int], np.random.Generator] = {}
        self._last: dict[tuple[int, int, str], float] = {}
        # (robot, target, sensor) → the place of the last counted reading (sensors with a viewpoint rule)
        self._last_xy: dict[tuple[int, int, str], tuple[float, float]] = {}
        self.seq: dict[int, int] = {}
        self.counts = {s: 0 for s in SENSORS}

    def rng(self, robot: int, sensor: str) -> np.random.Generator:
        key = (robot, SENSORS.index(sensor))
        g = self._streams.get(key)
        if g is None:
            g = self._streams[key] = stream(self.seed, STREAM_KEY, *key)
        return g

    def due(self, robot: int, target: int, sensor: str, t: float, xy: tuple[float, float] | None = None) -> bool:
        """May ``robot``, at ``xy``, take a ``sensor`` measurement of ``target`` at sim time t?"""
        last = self._last.get((robot, target, sensor))
        if last is not None and t - last < self.intervals[sensor] - _EPS:
            return False
        base = self.baselines.get(sensor, 0.0)
        if base > 0 and xy is not None:
            prev = self._last_xy.get((robot, target, sensor))
            if prev is not None and math.hypot(xy[0] - prev[0], xy[1] - prev[1]) < base - _EPS:
                return False
        return True

    def measure(self, robot: int, target: int, sensor: Sensor, k: int, t: float,
                xy: tuple[float, float] | None = None) -> Measurement | None:
        """A measurement z ~ p(z | x_target, λ_target, sensor), or None when not due (:meth:`due`)."""
        if not self.due(robot, target, sensor, t, xy):
            return None
        self._last[(robot, target, sensor)] = t
        if xy is not None and self.baselines.get(sensor, 0.0) > 0:
            self._last_xy[(robot, target, sensor)] = (float(xy[0]), float(xy[1]))
        lam = self.conditions[target]
        z = draw(self._cum[sensor][lam, self.true_classes[target]], self.rng(robot, sensor))
        seq = self.seq.get(robot, 0)
        self.seq[robot] = seq + 1
        self.counts[sensor] += 1
        return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor,
                           z=z, condition=lam, k=k, t=t)

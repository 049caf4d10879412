"""Sampling the sensor model (1), X → Z ← λ, with one random stream per (robot, sensor).

- λ (the environmental condition at a target) is drawn once per target from p(λ), from a stream of
  its own: ``SeedSequence(seed, spawn_key=(COND_KEY, target_id))``.
- z is drawn from p(z | x, λ, sensor) for each measurement, from the stream of the measuring
  (robot, sensor): ``SeedSequence(seed, spawn_key=(STREAM_KEY, robot, sensor_index))`` — i.e.
  spawned from ``SeedSequence(seed)`` by robot index, so adding robots or targets leaves every
  other stream unchanged, and no result depends on the order robots are processed in.
- At most one measurement per (robot, target, sensor) per measurement interval of sim time.
- Measurement ids are (robot, seq); seq counts per robot for the whole run (agent restarts do not
  reset it: the world keeps counting).
"""

from __future__ import annotations

import numpy as np

from runtime.messages import Measurement
from runtime.sensor_model import SENSORS, SensorModel

STREAM_KEY = 1  # spawn-key branch of the world's (robot, sensor) streams
COND_KEY = 2  # spawn-key branch of the per-target condition draws
_EPS = 1e-9


def stream(seed: int, *key: int) -> np.random.Generator:
    """The generator of spawn key ``key`` under ``SeedSequence(seed)``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


def draw(cum: np.ndarray, rng: np.random.Generator) -> int:
    """One index drawn from the categorical distribution with cumulative probabilities ``cum``."""
    return min(int(np.searchsorted(cum, rng.random(), side="right")), len(cum) - 1)


class MeasurementModel:
    """Draws conditions once and measurements on demand, under the interval rule."""

    def __init__(self, model: SensorModel, seed: int, true_classes: dict[int, int],
                 intervals: dict[str, float]):
        self.model = model
        self.seed = int(seed)
        self.true_classes = dict(true_classes)
        self.intervals = dict(intervals)
        cond_cum = np.cumsum(model.cond_prior)
        self.conditions = {tid: draw(cond_cum, stream(self.seed, COND_KEY, tid)) for tid in sorted(true_classes)}
        self._cum = {s: np.cumsum(model.table(s), axis=-1) for s in SENSORS}
        self._streams: dict[tuple[int, int], np.random.Generator] = {}
        self._last: dict[tuple[int, int, str], float] = {}
        self.seq: dict[int, int] = {}
        self.counts = {s: 0 for s in SENSORS}

    def rng(self, robot: int, sensor: str) -> np.random.Generator:
        key = (robot, SENSORS.index(sensor))
        g = self._streams.get(key)
        if g is None:
            g = self._streams[key] = stream(self.seed, STREAM_KEY, *key)
        return g

    def due(self, robot: int, target: int, sensor: str, t: float) -> bool:
        """May ``robot`` take a ``sensor`` measurement of ``target`` at sim time t?"""
        last = self._last.get((robot, target, sensor))
        return last is None or t - last >= self.intervals[sensor] - _EPS

    def measure(self, robot: int, target: int, sensor: str, k: int, t: float) -> Measurement | None:
        """A measurement z ~ p(z | x_target, λ_target, sensor), or None inside the interval."""
        if not self.due(robot, target, sensor, t):
            return None
        self._last[(robot, target, sensor)] = t
        lam = self.conditions[target]
        z = draw(self._cum[sensor][lam, self.true_classes[target]], self.rng(robot, sensor))
        seq = self.seq.get(robot, 0)
        self.seq[robot] = seq + 1
        self.counts[sensor] += 1
        return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor,  # type: ignore[arg-type]
                           z=z, condition=lam, k=k, t=t)

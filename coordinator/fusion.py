"""Exact Bayesian fusion of class measurements, in log space, idempotent by measurement id.

For one target with class X and the sensor model (1), X → Z ← λ, the posterior after measurements
z_1 … z_n taken under conditions λ_i with sensors s_i is

    b(x) ∝ p(x) Π_i p(z_i | x, λ_i, s_i)                                              (1)

kept as a sum of log-likelihoods per target (probabilities floored at ``LOG_FLOOR`` so that a zero in a
table cannot make the belief undefined). Each measurement carries a run-unique id (robot, seq): adding
the same id twice changes nothing, so beliefs do not depend on duplicates, on the order of arrival, or on
whether a measurement came live or was pulled back from an agent's log.

Pure: numpy only, no bus, no rerun.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable

import numpy as np

from hysense.runtime.messages import Measurement
from hysense.runtime.prior import starting_log_belief
from hysense.runtime.sensor_model import SensorModel

LOG_FLOOR = 1e-12  # smallest probability taken into a log

MeasId = tuple[int, int]


def log_floor(p: np.ndarray) -> np.ndarray:
    """log(max(p, LOG_FLOOR)), elementwise (natural log)."""
    return np.log(np.maximum(np.asarray(p, dtype=float), LOG_FLOOR))


def measurement_problem(model: SensorModel, m: Measurement) -> str | None:
    """Why ``m`` cannot be fused with ``model`` (unknown sensor, z or λ out of range), or None."""
    if m.sensor not in model.tables:
        return f"unknown sensor {m.sensor!r}"
    table = model.table(m.sensor)
    if not 0 <= m.condition < table.shape[0]:
        return f"condition {m.condition} out of range (model has {table.shape[0]})"
    if not 0 <= m.z < table.shape[2]:
        return f"z {m.z} out of range (model has {table.shape[2]} outcomes)"
    return None


def log_likelihood(model: SensorModel, sensor: str, condition: int, z: int) -> np.ndarray:
    """(K,) log p(z | x, λ=condition, sensor) over x, floored: one factor of (1)."""
    return log_floor(model.likelihood(sensor, condition, z))


def normalize_log(logp: np.ndarray) -> np.ndarray:
    """exp(logp) / Σ exp(logp), computed stably (subtract the max first)."""
    a = np.asarray(logp, dtype=float)
    e = np.exp(a - a.max())
    return e / e.sum()


@dataclasses.dataclass
class TargetBelief:
    """The fused belief of one target: log p(x) + Σ_i log p(z_i | x, λ_i, s_i) over x, (1).

    ``condition`` is λ_j, known from the first measurement carrying it (the world draws it once per
    target); ``conflicts`` counts later measurements that reported a different λ (they are still fused
    with their own λ, which is what the likelihood of that measurement is)."""

    log_prior: np.ndarray
    log_lik: np.ndarray
    ids: set[MeasId] = dataclasses.field(default_factory=set)
    condition: int | None = None
    conflicts: int = 0
    n_wide: int = 0
    n_accurate: int = 0
    # b(x) of the (log_prior, log_lik) it was computed from: the coordinator reads beliefs many times per
    # tick (τ checks, values, the plan) and they change only when a measurement is fused
    _cache: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = dataclasses.field(
        default=None, init=False, repr=False, compare=False)

    # the target's prior knowledge (runtime/prior.py): p_j(x) and the survey's wide readings, kept so that
    # the survey's factor is re-evaluated under λ once λ is observed (it was the λ-mixture until then)
    prior: np.ndarray | None = None
    survey: tuple[int, ...] = ()
    _model: SensorModel | None = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def from_prior(cls, prior: np.ndarray, survey: tuple[int, ...] = (), condition: int | None = None,
                   model: SensorModel | None = None) -> TargetBelief:
        """The belief before any robot's measurement: p_j(x), times the survey's likelihood (which
        needs ``model``) under λ when it is known (``condition``), else under the λ-mixture."""
        p = np.asarray(prior, dtype=float)
        if survey and model is None:
            raise ValueError("a survey needs the sensor model")
        b = cls(log_prior=log_floor(p), log_lik=np.zeros(len(p)), condition=condition, prior=p,
                survey=tuple(survey), _model=model)
        b._set_log_prior()
        return b

    def _set_log_prior(self) -> None:
        if self.survey and self._model is not None and self.prior is not None:
            self.log_prior = starting_log_belief(self.prior, self._model.table("wide"), self.survey, self.condition,
                                                 self._model.cond_prior)

    def add(self, model: SensorModel, m: Measurement) -> bool:
        """Fuse ``m``; False (and no change) if its id was fused before. ``m`` must be valid for
        ``model`` (see :func:`measurement_problem`)."""
        if m.id in self.ids:
            return False
        self.ids.add(m.id)
        self.log_lik = self.log_lik + log_likelihood(model, m.sensor, m.condition, m.z)
        if self.condition is None:
            self.condition = m.condition
            self._set_log_prior()
        elif self.condition != m.condition:
            self.conflicts += 1
        if m.sensor == "accurate":
            self.n_accurate += 1
        else:
            self.n_wide += 1
        return True

    @property
    def belief(self) -> np.ndarray:
        """(K,) b(x), normalised (read-only: it is cached until the next fusion)."""
        c = self._cache
        if c is not None and c[0] is self.log_prior and c[1] is self.log_lik:
            return c[2]
        b = normalize_log(self.log_prior + self.log_lik)
        b.flags.writeable = False
        self._cache = (self.log_prior, self.log_lik, b, float(b.max()))
        return b

    @property
    def top(self) -> float:
        """max_x b(x), the number τ is checked against (cached with the belief: the coordinator checks
        every target against τ several times a tick, and numpy's max cost more than the rest)."""
        c = self._cache
        if c is None or c[0] is not self.log_prior or c[1] is not self.log_lik:
            self.belief  # noqa: B018 - fills the cache
            c = self._cache
            assert c is not None
        return c[3]

    @property
    def n(self) -> int:
        return len(self.ids)


def fuse_all(model: SensorModel, measurements: Iterable[Measurement],
             start: Callable[[int], TargetBelief] | None = None) -> dict[int, TargetBelief]:
    """From-scratch fusion: every distinct measurement id once, in id order, per target; measurements
    invalid for ``model`` are skipped. ``start(j)`` gives target j's belief before any measurement
    (default: the model's prior). The reference the incremental beliefs are audited against."""
    unique: dict[MeasId, Measurement] = {}
    for m in measurements:
        if measurement_problem(model, m) is None:
            unique.setdefault(m.id, m)
    out: dict[int, TargetBelief] = {}
    for mid in sorted(unique):
        m = unique[mid]
        b = out.get(m.target)
        if b is None:
            b = out[m.target] = start(m.target) if start is not None else TargetBelief.from_prior(model.prior)
        b.add(model, m)
    return out


def max_belief_difference(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> float:
    """max |a_j(x) − b_j(x)| over targets and classes; a target present on one side only counts as 1.0
    (a belief missing on one side is as wrong as a belief can be)."""
    err = 0.0
    for j in set(a) | set(b):
        if j not in a or j not in b:
            return 1.0
        err = max(err, float(np.max(np.abs(np.asarray(a[j]) - np.asarray(b[j])))))
    return err

"""Prior knowledge of the targets (paper §II "prior information, such as airborne sensor measurements",
§VII's cursory measurements by other vehicles): conditions λ drawn from the seed, a cursory survey of
wide readings, and the starting belief they give. Pure functions over numpy arrays.

Every draw comes from a stream of its own under ``SeedSequence(seed)``, keyed by the target id, so a
target's λ and survey do not depend on how many robots or other targets there are, and every
condition of a sweep (which changes policies, not the seed) sees the same survey.

- λ_j: ``SeedSequence(seed, spawn_key=(COND_KEY, j))``, one categorical draw from p(λ) — the world
  uses the same λ_j for every measurement of target j (sensor model (1)).
- Survey of target j: ``SeedSequence(seed, spawn_key=(SURVEY_KEY, j))`` draws the number of passes
  n_j uniformly in [LO, HI], then z_1 … z_n ~ p(z | x_j, λ_j, wide), the wide sensor's table under
  the target's true class and condition.
- Starting belief (1) with the survey's readings as the first factors:
  b_0(x) ∝ p_j(x) Π_i p(z_i | x, λ_j, wide) when λ_j is known; while it is not, the readings share
  one unknown λ, so b_0(x) ∝ p_j(x) Σ_λ p(λ) Π_i p(z_i | x, λ, wide) (exact, not a product of
  per-reading mixtures).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

COND_KEY = 2  # spawn-key branch of the per-target condition draws
SURVEY_KEY = 3  # spawn-key branch of the per-target survey draws
LOG_FLOOR = 1e-12  # smallest probability taken into a log (as coordinator.fusion)
Probs = Sequence[float] | np.ndarray  # a distribution over classes or conditions, as a list, tuple or array
Table = Sequence[Sequence[Sequence[float]]] | np.ndarray  # a sensor's p(z | x, λ), (L, K, M), nested or an array


@dataclasses.dataclass(frozen=True)
class PriorKnowledge:
    """What is known of a target before t = 0: p_j(x) (None: the model's prior), the survey's wide
    readings, and λ when it is known a priori."""

    prior: Sequence[float] | None = None
    survey: Sequence[int] = ()
    condition: int | None = None

    @classmethod
    def of(cls, target: Any) -> PriorKnowledge:
        """A scenario target's public prior knowledge (its λ only where it is known a priori)."""
        return cls(target.prior, tuple(target.survey or ()), target.condition if target.condition_known else None)


def stream(seed: int, *key: int) -> np.random.Generator:
    """The generator of spawn key ``key`` under ``SeedSequence(seed)``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)))


def draw(cum: np.ndarray, rng: np.random.Generator) -> int:
    """One index drawn from the categorical distribution with cumulative probabilities ``cum``."""
    return min(int(np.searchsorted(cum, rng.random(), side="right")), len(cum) - 1)


def draw_condition(cond_prior: Probs, seed: int, target: int) -> int:
    """λ_j ~ p(λ), from the target's own stream."""
    return draw(np.cumsum(np.asarray(cond_prior, dtype=float)), stream(seed, COND_KEY, target))


def draw_survey(wide: Table, true_class: int, condition: int, passes: tuple[int, int], seed: int,
                target: int) -> tuple[int, ...]:
    """The survey's readings of one target: n ~ U{LO, …, HI}, then n draws of z ~ p(z | x, λ, wide).

    ``wide`` is the (L, K, M) table p(z | x, λ) of the wide sensor."""
    lo, hi = int(passes[0]), int(passes[1])
    rng = stream(seed, SURVEY_KEY, target)
    n = int(rng.integers(lo, hi + 1))
    cum = np.cumsum(np.asarray(wide, dtype=float)[condition, true_class])
    return tuple(draw(cum, rng) for _ in range(n))


def survey_log_likelihood(wide: Table, survey: Sequence[int], condition: int | None,
                          cond_prior: Probs) -> np.ndarray:
    """(K,) log p(z_1 … z_n | x) of the survey's readings: under λ when it is known, else the
    λ-mixture Σ_λ p(λ) Π_i p(z_i | x, λ) (module docstring). Zeros for an empty survey."""
    w = np.asarray(wide, dtype=float)
    n_l, n_k, _ = w.shape
    if not len(survey):
        return np.zeros(n_k)
    zs = np.asarray(survey, dtype=int)
    per_l = np.log(np.maximum(w[:, :, zs], LOG_FLOOR)).sum(axis=2)  # (L, K): log Π_i p(z_i | x, λ)
    if condition is not None:
        return per_l[int(condition)]
    logw = np.log(np.maximum(np.asarray(cond_prior, dtype=float), LOG_FLOOR))[:, None]
    a = per_l + logw
    top = a.max(axis=0)
    return top + np.log(np.exp(a - top).sum(axis=0))


def starting_log_belief(prior: Probs, wide: Table, survey: Sequence[int], condition: int | None,
                        cond_prior: Probs) -> np.ndarray:
    """(K,) log p_j(x) + log p(survey | x): the unnormalised log of the starting belief b_0 (module docstring)."""
    return np.log(np.maximum(np.asarray(prior, dtype=float), LOG_FLOOR)) + \
        survey_log_likelihood(wide, survey, condition, cond_prior)


def starting_belief(prior: Probs, wide: Table, survey: Sequence[int], condition: int | None,
                    cond_prior: Probs) -> np.ndarray:
    """(K,) b_0(x), normalised."""
    a = starting_log_belief(prior, wide, survey, condition, cond_prior)
    e = np.exp(a - a.max())
    return e / e.sum()


def map_class(belief: Probs) -> int | None:
    """The MAP class of a belief when it is unique, else None (a tie, e.g. a uniform belief)."""
    b = np.asarray(belief, dtype=float)
    if not len(b):
        return None
    top = b.max()
    winners = np.flatnonzero(b >= top - 1e-12)
    return int(winners[0]) if len(winners) == 1 else None


def w_count(beliefs: Mapping[int, Probs], truth: Mapping[int, int], tau: float | None) -> int:
    """W of (30): targets whose MAP class is unique and is the true class; with ``tau`` (the stopping
    rule "classified") also with max_x b(x) ≥ τ. The same count over the starting beliefs is W0."""
    n = 0
    for tid, b in beliefs.items():
        x = map_class(b)
        if x is not None and truth.get(tid) == x and (tau is None or max(b) >= tau):
            n += 1
    return n

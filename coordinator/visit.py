"""What a visit to a target is worth, seeing both sensors, with λ averaged over its posterior (ours).

The paper's V (coordinator/info.py, I(X; Z | λ) of the next accurate reading) stays the paper's
method's value. The values here are for our policies (``info-tau``); they differ from V in three ways.

1. **A visit brings readings of both sensors.** A robot that drives to a target and takes n accurate
   readings of it also collects the wide readings its route offers: the wide sensor reads a target in
   G (radius R_G) at most once per interval and, with ``sensors.wide.min_baseline``, only from a place
   that far from its last counted reading. So one wide reading comes per

       s_w = max(wide.min_baseline, v_max · wide.interval)  metres of route inside G,        (V1)

   and the route inside G of a visit from distance d (to the target's footprint) with n accurate
   readings is the approach from where G first reaches the target to where S does, plus the moves to
   new viewpoints between accurate readings:

       L(d, n) = clip(d − r_S, 0, R_G − r_S) + (n − 1) · s_a,   n_w(d, n) = ⌊L(d, n) / s_w⌋,    (V2)

   with r_S the distance at which the accurate sensor reads the target (a point of its reduced FOV's
   radial range) and s_a = max(accurate.min_baseline, v_max · accurate.interval) the move between two
   accurate readings. The travel of the visit is T(d, n) = max(d − r_S, 0) + (n − 1) · s_a.       (V3)
   This is a model, not a plan: it ignores detours and a route that meets the target at an angle.

2. **λ is averaged over what is known of the target.** Every reading carries λ (the world reports it
   with the reading), so a target's λ is unknown only before its first reading, when all that is known
   is its prior p_j(x) and its survey's wide readings s_1 … s_m. Then

       p(x, λ | s) ∝ p_j(x) p(λ) Π_i p(s_i | x, λ, wide),                                       (V4)

   p(λ | s) = Σ_x p(x, λ | s) and b_λ(x) = p(x | λ, s); the coordinator's belief is their mixture
   b = Σ_λ p(λ | s) b_λ. A visit's readings are drawn under one λ; they reveal it, and the belief
   after them is b_λ updated by them (the survey's factor re-evaluated under λ, as the fusion does).
   With λ known, p(λ | ·) is a point mass and b_λ = b.

3. **Exact over the readings' multisets.** Under λ the n accurate readings and the n_w wide ones are
   exchangeable given x, so the outcome of a visit is a pair of count vectors (c_a, c_w), with

       P(c_a, c_w | λ) = Σ_x b_λ(x) · mult(c_a) Π_z p_a(z | x, λ)^{c_a,z} · mult(c_w) Π_z p_w(z | x, λ)^{c_w,z},
       b'(x) ∝ b_λ(x) Π_z p_a(z | x, λ)^{c_a,z} Π_z p_w(z | x, λ)^{c_w,z}.                      (V5)

From (V5):

- the information of a visit, I(X; Λ, Z_visit | s) = H(b) − Σ_λ p(λ | s) Σ_c P(c | λ) H(b'_c) (bits):
  the entropy the visit is expected to remove, λ's revelation included;                         (V6)
- the expected score of a target under the user's count (a target counts +1 when its MAP class is
  true with max b ≥ τ, −wrong_cost when max b ≥ τ on a wrong class). With only beliefs at hand, the
  probability that the MAP class is the true one is max b, so the expected score of a belief is

       S(b) = 1[max b ≥ τ] · (max b − wrong_cost · (1 − max b)),                                 (V7)

  and the expected rise from a visit is ΔS = Σ_λ p(λ | s) Σ_c P(c | λ) S(b'_c) − S(b).          (V8)
  Since the beliefs are the model's posteriors, Σ_c P(c) 1[max b'_c ≥ τ] max b'_c is exactly the
  probability that after the visit max b ≥ τ on the true class (tests/test_coord_visit.py checks it
  against enumeration over the true class and every ordered outcome).

Pure: numpy only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from hysense.coordinator.info import _multisets, entropy
from hysense.runtime.prior import Probs

_LOG_FLOOR = 1e-300


@dataclasses.dataclass(frozen=True)
class VisitModel:
    """The route model (V1)–(V3) of a visit: how many wide readings come with it and how far it drives."""

    wide_range: float  # R_G, m
    wide_step: float  # s_w of (V1), m of route per wide reading
    acc_step: float  # s_a, m between two accurate readings of one target
    reach: float  # r_S, m: distance from the target at which the accurate sensor reads it
    max_wide: int = 12  # cap on n_w (a long route inside G), to bound the enumeration

    @classmethod
    def of(cls, wide_range: float, wide_interval: float, wide_baseline: float, acc_interval: float,
           acc_baseline: float, v_max: float, reach: float, max_wide: int = 12) -> VisitModel:
        """(V1) and s_a from the sensors' rules and the robots' top speed."""
        return cls(float(wide_range), max(float(wide_baseline), v_max * wide_interval, 1e-6),
                   max(float(acc_baseline), v_max * acc_interval), float(reach), int(max_wide))

    def wide_readings(self, d: float, n: int) -> int:
        """n_w(d, n) of (V2): the wide readings a visit from distance d with n accurate readings brings."""
        approach = min(max(d - self.reach, 0.0), max(self.wide_range - self.reach, 0.0))
        route = approach + max(n - 1, 0) * self.acc_step
        return min(int(math.floor(route / self.wide_step + 1e-9)), self.max_wide)

    def travel(self, d: float, n: int) -> float:
        """T(d, n) of (V3), m."""
        return max(d - self.reach, 0.0) + max(n - 1, 0) * self.acc_step


def condition_posterior(prior: Probs, wide: np.ndarray, survey: Sequence[int],
                        cond_prior: Probs) -> tuple[np.ndarray, np.ndarray]:
    """(V4): p(λ | s) (L,) and b_λ(x) = p(x | λ, s) (L, K) from a target's prior p_j(x), its survey's
    wide readings and p(λ)."""
    w = np.asarray(wide, dtype=float)
    n_l, n_k, _ = w.shape
    logp = np.log(np.maximum(np.asarray(prior, dtype=float), _LOG_FLOOR))[None, :] + \
        np.log(np.maximum(np.asarray(cond_prior, dtype=float), _LOG_FLOOR))[:, None]  # (L, K)
    zs = np.asarray(list(survey), dtype=int)
    if len(zs):
        logp = logp + np.log(np.maximum(w[:, :, zs], _LOG_FLOOR)).sum(axis=2)
    joint = np.exp(logp - logp.max())
    p_lam = joint.sum(axis=1)
    b_lam = joint / p_lam[:, None]
    return p_lam / p_lam.sum(), b_lam


def known_condition(belief: Probs, condition: int, n_conditions: int) -> tuple[np.ndarray, np.ndarray]:
    """(V4) with λ known: a point mass on ``condition`` and b_λ = b for every λ (only that row is weighted)."""
    b = np.asarray(belief, dtype=float)
    p = np.zeros(n_conditions)
    p[int(condition)] = 1.0
    return p, np.tile(b, (n_conditions, 1))


def outcomes(belief_l: np.ndarray, acc_l: np.ndarray, wide_l: np.ndarray, n_acc: int, n_wide: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """(V5) under one λ: P(c_a, c_w) (C,) over the outcome multisets and the beliefs b' (C, K) after them.

    ``acc_l``, ``wide_l`` are the (K, M) tables p(z | x, λ) of the two sensors."""
    b = np.asarray(belief_l, dtype=float)
    la = np.log(np.maximum(np.asarray(acc_l, dtype=float), _LOG_FLOOR))
    lw = np.log(np.maximum(np.asarray(wide_l, dtype=float), _LOG_FLOOR))
    ca, ka = _multisets(la.shape[1], n_acc)
    cw, kw = _multisets(lw.shape[1], n_wide)
    loglik = (ca @ la.T)[:, None, :] + (cw @ lw.T)[None, :, :]  # (A, W, K)
    joint = b[None, None, :] * np.exp(loglik)
    coef = ka[:, None] * kw[None, :]
    pz = joint.sum(axis=2)  # (A, W): one ordered tuple of these counts
    ok = pz > 0
    post = joint[ok] / pz[ok][:, None]
    return (coef * pz)[ok], post


def score_of(beliefs: np.ndarray, tau: float, wrong_cost: float) -> np.ndarray:
    """(V7) S(b) per row: 1[max b ≥ τ] · (max b − wrong_cost · (1 − max b))."""
    top = np.asarray(beliefs, dtype=float).max(axis=-1)
    return np.where(top >= tau, top - wrong_cost * (1.0 - top), 0.0)


def _mix(p_lam: np.ndarray) -> list[int]:
    return [lam for lam in range(len(p_lam)) if p_lam[lam] > 0]


def visit_information(p_lam: np.ndarray, b_lam: np.ndarray, acc: np.ndarray, wide: np.ndarray,
                      n_acc: int, n_wide: int) -> float:
    """(V6): the entropy a visit with ``n_acc`` accurate and ``n_wide`` wide readings is expected to
    remove, with λ over p(λ | ·) (``condition_posterior`` or ``known_condition``). Bits, ≥ 0.
    ``acc``, ``wide``: the (L, K, M) tables."""
    b = (np.asarray(p_lam)[:, None] * np.asarray(b_lam)).sum(axis=0)
    after = 0.0
    for lam in _mix(p_lam):
        pc, post = outcomes(b_lam[lam], acc[lam], wide[lam], n_acc, n_wide)
        after += p_lam[lam] * float(np.sum(pc * entropy(post, axis=-1)))
    return max(float(entropy(b)) - after, 0.0)


def expected_score(p_lam: np.ndarray, b_lam: np.ndarray, acc: np.ndarray, wide: np.ndarray, n_acc: int,
                   n_wide: int, tau: float, wrong_cost: float) -> float:
    """Σ_λ p(λ | ·) Σ_c P(c | λ) S(b'_c): the expected score (V7) of the target after the visit."""
    total = 0.0
    for lam in _mix(p_lam):
        pc, post = outcomes(b_lam[lam], acc[lam], wide[lam], n_acc, n_wide)
        total += p_lam[lam] * float(np.sum(pc * score_of(post, tau, wrong_cost)))
    return total


def score_gain(p_lam: np.ndarray, b_lam: np.ndarray, acc: np.ndarray, wide: np.ndarray, n_acc: int,
               n_wide: int, tau: float, wrong_cost: float) -> float:
    """ΔS of (V8): the expected rise of the target's score (V7) from a visit. Can be negative (a
    target at τ whose next readings may pull it below, or push it over on a wrong class)."""
    b = (np.asarray(p_lam)[:, None] * np.asarray(b_lam)).sum(axis=0)
    now = float(score_of(b[None, :], tau, wrong_cost)[0])
    return expected_score(p_lam, b_lam, acc, wide, n_acc, n_wide, tau, wrong_cost) - now

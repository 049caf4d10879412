"""Information of a target's class: entropy, the paper's information value, and marginal values.

With a belief b(x) over K classes and a sensor table p(z | x, λ) (L × K × M) of the sensor model (1):

- entropy H(X) = −Σ_x b(x) log2 b(x);
- predictive p(z | λ) = Σ_x b(x) p(z | x, λ);
- the information value of the next measurement, the paper's conditional mutual information
  V = I(X; Z | λ) = H(p(z | λ)) − Σ_x b(x) H(p(· | x, λ)), O(K·M) and exact; while the target's λ is
  still unknown, V = Σ_λ p(λ) I(X; Z | λ) (λ is observed with the measurement, so this is I(X; Z | Λ));
- the marginal value of one more measurement given n others of the same target already committed,
  E_{z_1..z_n}[V(b_{z_1..z_n})] = I(X; Z_{n+1} | Z_1..Z_n, λ), by exact enumeration of the outcome
  multisets (the n committed measurements are exchangeable);
- the classification gain of the next measurement (ours, for policy ``info-voi``): the expected rise
  of the probability that the target counts in W (its MAP class unique and true),
  G = Σ_z p(z | λ) P_W(b_z) − P_W(b), with P_W(b) = max_x b(x) when the maximum is unique, else 0 —
  the value of the measurement's information for a 0–1 loss on the class (probability, not bits).

All in bits unless said. Pure: numpy only.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np


def entropy(p: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """Shannon entropy in bits along ``axis`` (0 log 0 = 0)."""
    q = np.asarray(p, dtype=float)
    lg = np.zeros_like(q)
    np.log2(q, out=lg, where=q > 0)
    h = -(q * lg).sum(axis=axis)
    return float(h) if np.ndim(h) == 0 else h


def mutual_information_rows(beliefs: np.ndarray, table_l: np.ndarray) -> np.ndarray:
    """I(X; Z | λ) for each row of ``beliefs`` (N, K) with one (K, M) table; bits, clipped at 0."""
    b = np.asarray(beliefs, dtype=float)
    t = np.asarray(table_l, dtype=float)
    v = entropy(b @ t, axis=-1) - b @ entropy(t, axis=1)
    return np.maximum(v, 0.0)


def mutual_information(belief: np.ndarray, table_l: np.ndarray) -> float:
    """I(X; Z | λ) = H(p(z | λ)) − Σ_x b(x) H(p(· | x, λ)), bits, for one condition's (K, M) table.

    Clipped at 0 against rounding (I is non-negative)."""
    return float(mutual_information_rows(np.asarray(belief, dtype=float)[None, :], table_l)[0])


def info_value(belief: np.ndarray, table: np.ndarray, condition: int | None,
               cond_prior: np.ndarray) -> float:
    """The paper's information value V_j = I(X_j; Z | λ_j) of the next measurement with ``table``
    (L, K, M); averaged over p(λ) while ``condition`` is None. Bits."""
    t = np.asarray(table, dtype=float)
    if condition is not None:
        return mutual_information(belief, t[condition])
    w = np.asarray(cond_prior, dtype=float)
    return float(sum(w[lam] * mutual_information(belief, t[lam]) for lam in range(t.shape[0])))


@functools.lru_cache(maxsize=64)
def _multisets(m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Count vectors (C, m) of every multiset of n outcomes out of m, and their multinomial
    coefficients (C,) (the number of ordered tuples with those counts)."""
    if n == 0:
        return np.zeros((1, m), dtype=int), np.ones(1)
    counts = []
    coef = []
    for combo in itertools.combinations_with_replacement(range(m), n):
        c = np.bincount(np.asarray(combo, dtype=int), minlength=m)
        counts.append(c)
        coef.append(math.factorial(n) / math.prod(math.factorial(int(k)) for k in c))
    out = np.asarray(counts), np.asarray(coef, dtype=float)
    for a in out:
        a.setflags(write=False)
    return out


def marginal_value_given(belief: np.ndarray, table_l: np.ndarray, committed: int) -> float:
    """E_{z_S}[I(X; Z | b_{z_S})] for ``committed`` = |S| measurements already planned of the same
    target under the same condition (one (K, M) table): the value of one more robot on it. Bits.

    Exact: sums over outcome multisets c with weight multinomial(c) · Σ_x b(x) Π_z p(z|x)^{c_z}."""
    b = np.asarray(belief, dtype=float)
    t = np.asarray(table_l, dtype=float)
    if committed <= 0:
        return mutual_information(b, t)
    counts, coef = _multisets(t.shape[1], committed)
    logt = np.log(np.maximum(t, 1e-300))  # (K, M); a zero entry gives a likelihood that underflows to 0
    joint = b[None, :] * np.exp(counts @ logt.T)  # (C, K): b(x) Π_z p(z|x)^{c_z}, one ordered tuple
    pz = joint.sum(axis=1)  # (C,) p(one ordered tuple with counts c)
    ok = pz > 0
    post = joint[ok] / pz[ok, None]
    total = float(np.sum(coef[ok] * pz[ok] * mutual_information_rows(post, t)))
    return max(total, 0.0)


def marginal_value(belief: np.ndarray, table: np.ndarray, condition: int | None, cond_prior: np.ndarray,
                   committed: int) -> float:
    """Marginal value of one more measurement given ``committed`` others (see
    :func:`marginal_value_given`), averaged over p(λ) while ``condition`` is None. Bits.
    ``committed = 0`` gives :func:`info_value`."""
    t = np.asarray(table, dtype=float)
    if condition is not None:
        return marginal_value_given(belief, t[condition], committed)
    w = np.asarray(cond_prior, dtype=float)
    return float(sum(w[lam] * marginal_value_given(belief, t[lam], committed) for lam in range(t.shape[0])))


def slot_values(belief: np.ndarray, table: np.ndarray, condition: int | None, cond_prior: np.ndarray,
                slots: int) -> np.ndarray:
    """(slots,) the value of the 1st, 2nd, … robot on one target: marginal_value with 0, 1, … committed.
    Non-increasing in expectation (information is submodular)."""
    return np.array([marginal_value(belief, table, condition, cond_prior, s) for s in range(slots)])


def _p_correct(beliefs: np.ndarray) -> np.ndarray:
    """P_W(b) per row: max_x b(x) where the maximum is unique (a tie counts as no class), else 0."""
    b = np.asarray(beliefs, dtype=float)
    top = b.max(axis=-1)
    unique = (b >= top[..., None] - 1e-12).sum(axis=-1) == 1
    return np.where(unique, top, 0.0)


def classification_gain(belief: np.ndarray, table: np.ndarray, condition: int | None,
                        cond_prior: np.ndarray) -> float:
    """G = E_z[P_W(b_z)] − P_W(b) of the next measurement with ``table`` (L, K, M) (module docstring),
    averaged over p(λ) while ``condition`` is None. A probability in [0, 1]."""
    b = np.asarray(belief, dtype=float)
    t = np.asarray(table, dtype=float)
    lams = [condition] if condition is not None else list(range(t.shape[0]))
    w = [1.0] if condition is not None else list(np.asarray(cond_prior, dtype=float))
    now = float(_p_correct(b[None, :])[0])
    total = 0.0
    for wl, lam in zip(w, lams, strict=True):
        joint = b[:, None] * t[lam]  # (K, M): b(x) p(z | x, λ)
        pz = joint.sum(axis=0)
        ok = pz > 0
        post = (joint[:, ok] / pz[ok]).T  # (M', K): b_z
        total += wl * float(np.sum(pz[ok] * _p_correct(post)))
    return max(total - now, 0.0)

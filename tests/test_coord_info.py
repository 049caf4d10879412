"""Information value V = I(X; Z | λ) and the marginal value of one more robot, against Monte Carlo,
brute force and the bounds 0 ≤ V ≤ H(X)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hysense.coordinator import info
from hysense.runtime.sections import SensorModelCfg
from hysense.runtime.sensor_model import SensorModel

PAPER = SensorModel.from_cfg(SensorModelCfg())


def mc_information(rng: np.random.Generator, belief: np.ndarray, table_l: np.ndarray, n: int,
                   committed: int = 0) -> tuple[float, float]:
    """Monte Carlo I(X; Z_new | Z_1..Z_c) from n draws of (x, z_1..z_c, z_new) ~ b(x) Π p(z | x).

    The n draws are tallied into counts per outcome cell (the counts of n i.i.d. draws are exactly
    multinomial, so they are drawn as such: any n costs the same). Each draw scores
    log2 p(z_new | x) − log2 p(z_new | z_1..z_c), the posterior after the committed outcomes computed
    by plain Bayes in this test. Returns (estimate, standard error)."""
    k, m = table_l.shape
    cells = list(itertools.product(range(k), *[range(m)] * (committed + 1)))
    prob = np.array([belief[c[0]] * np.prod([table_l[c[0], z] for z in c[1:]]) for c in cells])
    counts = rng.multinomial(n, prob / prob.sum())
    score = np.zeros(len(cells))
    for i, (x, *zs) in enumerate(cells):
        post = belief.copy()
        for z in zs[:-1]:
            post = post * table_l[:, z]
            post /= post.sum()
        z_new = zs[-1]
        score[i] = np.log2(table_l[x, z_new]) - np.log2(post @ table_l[:, z_new])
    mean = float(counts @ score / n)
    var = float(counts @ (score - mean) ** 2 / n)
    return mean, float(np.sqrt(var / n))


@pytest.mark.parametrize("belief", [np.ones(3) / 3, np.array([0.7, 0.2, 0.1]), np.array([0.05, 0.5, 0.45])])
def test_value_agrees_with_monte_carlo(belief: np.ndarray) -> None:
    rng = np.random.default_rng(11)
    t = PAPER.table("accurate")[1]  # the poor condition: the harder, less symmetric table
    exact = info.mutual_information(belief, t)
    est, se = mc_information(rng, belief, t, 100_000_000)
    assert se < 2e-4
    assert abs(est - exact) < 1e-3


def test_value_averages_over_the_condition_prior_while_lambda_is_unknown() -> None:
    b = np.array([0.5, 0.3, 0.2])
    tab = PAPER.table("accurate")
    per = [info.mutual_information(b, tab[lam]) for lam in range(2)]
    assert per[0] > per[1] > 0  # good conditions are worth more
    v = info.info_value(b, tab, None, PAPER.cond_prior)
    assert v == pytest.approx(0.7 * per[0] + 0.3 * per[1], abs=1e-12)
    assert info.info_value(b, tab, 1, PAPER.cond_prior) == pytest.approx(per[1], abs=1e-12)


def test_value_bounds_on_random_cases() -> None:
    rng = np.random.default_rng(4)
    for _ in range(300):
        k, m = int(rng.integers(2, 6)), int(rng.integers(2, 6))
        b = rng.dirichlet(np.ones(k) * rng.choice([0.1, 1.0, 5.0]))
        t = rng.dirichlet(np.ones(m) * rng.choice([0.1, 1.0]), size=k)
        v = info.mutual_information(b, t)
        assert 0.0 <= v <= info.entropy(b) + 1e-12
        # a brute-force definition: Σ_x Σ_z p(x) p(z|x) log2 p(z|x)/p(z)
        pz = b @ t
        ref = sum(b[x] * t[x, z] * np.log2(t[x, z] / pz[z]) for x in range(k) for z in range(m)
                  if b[x] * t[x, z] > 0)
        assert v == pytest.approx(ref, abs=1e-10)


def test_uninformative_table_has_zero_value_and_perfect_sensor_full_value() -> None:
    b = np.array([0.6, 0.3, 0.1])
    flat = np.tile([0.2, 0.5, 0.3], (3, 1))  # p(z | x) does not depend on x
    assert info.mutual_information(b, flat) == pytest.approx(0.0, abs=1e-12)
    assert info.marginal_value_given(b, flat, 2) == pytest.approx(0.0, abs=1e-12)
    assert info.mutual_information(b, np.eye(3)) == pytest.approx(info.entropy(b), abs=1e-12)
    # a classified target (belief a point mass) has nothing left to learn
    assert info.mutual_information(np.array([1.0, 0.0, 0.0]), PAPER.table("accurate")[0]) == 0.0


def test_entropy_in_bits() -> None:
    assert info.entropy(np.ones(4) / 4) == pytest.approx(2.0)
    assert info.entropy(np.array([1.0, 0.0])) == 0.0
    np.testing.assert_allclose(info.entropy(np.array([[0.5, 0.5], [1.0, 0.0]]), axis=1), [1.0, 0.0])


def brute_marginal(b: np.ndarray, t: np.ndarray, committed: int) -> float:
    """E over ordered outcome tuples of the committed measurements of V(posterior): no multisets."""
    total = 0.0
    for zs in itertools.product(range(t.shape[1]), repeat=committed):
        joint = b * np.prod([t[:, z] for z in zs], axis=0) if zs else b.copy()
        pz = joint.sum()
        total += pz * info.mutual_information(joint / pz, t)
    return total


@pytest.mark.parametrize("committed", [0, 1, 2, 3])
def test_marginal_value_matches_enumeration_and_is_diminishing(committed: int) -> None:
    rng = np.random.default_rng(committed)
    for _ in range(20):
        k, m = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        b = rng.dirichlet(np.ones(k))
        t = rng.dirichlet(np.ones(m), size=k)
        got = info.marginal_value_given(b, t, committed)
        assert got == pytest.approx(brute_marginal(b, t, committed), abs=1e-10)
        nxt = info.marginal_value_given(b, t, committed + 1)
        assert -1e-12 <= nxt <= got + 1e-12  # submodular: each extra robot is worth less
    assert info.marginal_value_given(b, t, 0) == pytest.approx(info.mutual_information(b, t))


def test_marginal_value_agrees_with_monte_carlo() -> None:
    rng = np.random.default_rng(8)
    b = np.array([0.5, 0.3, 0.2])
    t = PAPER.table("accurate")[0]
    exact = info.marginal_value_given(b, t, 1)
    est, se = mc_information(rng, b, t, 100_000_000, committed=1)
    assert se < 2e-4
    assert abs(est - exact) < 1e-3
    assert exact < info.mutual_information(b, t)


def test_slot_values_with_unknown_condition() -> None:
    b = np.ones(3) / 3
    tab = PAPER.table("accurate")
    sv = info.slot_values(b, tab, None, PAPER.cond_prior, 3)
    ref = [0.7 * info.marginal_value_given(b, tab[0], s) + 0.3 * info.marginal_value_given(b, tab[1], s)
           for s in range(3)]
    np.testing.assert_allclose(sv, ref, atol=1e-12)
    assert sv[0] > sv[1] > sv[2] > 0

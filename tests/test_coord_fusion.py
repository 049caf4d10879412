"""Fusion (1): exact against brute-force enumeration of the joint, idempotent by measurement id."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hysense.coordinator.fusion import TargetBelief, fuse_all, measurement_problem
from hysense.runtime.messages import Measurement
from hysense.runtime.sections import SensorModelCfg
from hysense.runtime.sensor_model import SensorModel


def random_model(rng: np.random.Generator, k: int = 3, m: int = 3, n_lambda: int = 2) -> SensorModel:
    def table() -> list:
        t = rng.dirichlet(np.ones(m), size=(n_lambda, k))
        return t.tolist()

    cfg = SensorModelCfg(classes=[f"c{i}" for i in range(k)], prior=rng.dirichlet(np.ones(k)).tolist(),
                         conditions=[f"l{i}" for i in range(n_lambda)],
                         condition_prior=rng.dirichlet(np.ones(n_lambda)).tolist(),
                         wide=table(), accurate=table())
    return SensorModel.from_cfg(cfg)


def meas(seq: int, target: int, sensor: str, z: int, cond: int, robot: int = 0) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor, z=z,  # type: ignore[arg-type]
                       condition=cond, k=seq, t=0.1 * seq)


def brute_posterior(model: SensorModel, ms: list[Measurement]) -> np.ndarray:
    """p(x | z_1..z_n) by enumerating the full joint p(x, z_1..z_n | λ, s) over every outcome tuple
    and conditioning on the observed one (no logs, no shortcuts)."""
    k = model.n_classes
    n_out = [model.table(m.sensor).shape[2] for m in ms]
    joint = np.zeros((k, *n_out))
    for x in range(k):
        for zs in itertools.product(*[range(n) for n in n_out]):
            p = model.prior[x]
            for m, z in zip(ms, zs, strict=True):
                p *= model.table(m.sensor)[m.condition, x, z]
            joint[(x, *zs)] = p
    col = joint[(slice(None), *[m.z for m in ms])]
    return col / col.sum()


@pytest.mark.parametrize("seed", range(6))
def test_fusion_equals_brute_force_enumeration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = random_model(rng, k=int(rng.integers(2, 5)), m=int(rng.integers(2, 4)))
    ms = [meas(i, 7, str(rng.choice(["wide", "accurate"])), int(rng.integers(model.n_outcomes)),
               int(rng.integers(model.n_conditions))) for i in range(int(rng.integers(1, 6)))]
    b = TargetBelief.from_prior(model.prior)
    for m in ms:
        assert b.add(model, m)
    np.testing.assert_allclose(b.belief, brute_posterior(model, ms), rtol=1e-10, atol=1e-13)
    assert b.condition == ms[0].condition


def test_many_measurements_stay_finite_and_exact_in_log_space() -> None:
    """300 measurements underflow a product of probabilities; the log-space belief stays exact."""
    rng = np.random.default_rng(3)
    model = random_model(rng)
    ms = [meas(i, 0, "accurate", int(rng.integers(3)), 0) for i in range(300)]
    b = TargetBelief.from_prior(model.prior)
    for m in ms:
        b.add(model, m)
    t = model.table("accurate")[0]
    logp = np.log(model.prior) + sum(np.log(t[:, m.z]) for m in ms)
    ref = np.exp(logp - logp.max())
    assert np.all(np.isfinite(b.belief))
    np.testing.assert_allclose(b.belief, ref / ref.sum(), rtol=1e-9, atol=1e-300)


def test_zero_likelihood_is_floored_not_fatal() -> None:
    cfg = SensorModelCfg(wide=[[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]] * 2,
                         accurate=[[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]] * 2)
    model = SensorModel.from_cfg(cfg)
    b = TargetBelief.from_prior(model.prior)
    b.add(model, meas(0, 0, "accurate", 0, 0))
    b.add(model, meas(1, 0, "accurate", 1, 0))  # contradicts the first: impossible under the table
    assert np.all(np.isfinite(b.belief)) and abs(b.belief.sum() - 1) < 1e-12
    np.testing.assert_allclose(b.belief[:2], [0.5, 0.5])


def test_duplicate_measurements_change_nothing() -> None:
    rng = np.random.default_rng(1)
    model = random_model(rng)
    ms = [meas(i, 0, "accurate", int(rng.integers(3)), 1) for i in range(5)]
    b = TargetBelief.from_prior(model.prior)
    for m in ms:
        b.add(model, m)
    before = b.belief.copy()
    for m in ms:
        assert not b.add(model, m)
    # same id with different content (a corrupted re-send) is still the same measurement: ignored
    assert not b.add(model, meas(2, 0, "accurate", (ms[2].z + 1) % 3, 0))
    np.testing.assert_array_equal(b.belief, before)
    assert b.n == 5 and b.n_accurate == 5


def test_fusion_is_order_independent_and_matches_from_scratch() -> None:
    rng = np.random.default_rng(2)
    model = random_model(rng)
    ms = [meas(i, int(rng.integers(3)), str(rng.choice(["wide", "accurate"])), int(rng.integers(3)),
               int(rng.integers(2)), robot=int(rng.integers(2))) for i in range(40)]
    ms = list({m.id: m for m in ms}.values())
    scratch = fuse_all(model, ms + ms[:10])  # duplicates in the input too
    for _ in range(3):
        order = rng.permutation(len(ms))
        inc: dict[int, TargetBelief] = {}
        for i in order:
            m = ms[i]
            inc.setdefault(m.target, TargetBelief.from_prior(model.prior)).add(model, m)
        assert set(inc) == set(scratch)
        for j in inc:
            np.testing.assert_allclose(inc[j].belief, scratch[j].belief, rtol=0, atol=1e-12)
            assert inc[j].ids == scratch[j].ids


def test_measurement_problem_rejects_out_of_range() -> None:
    model = random_model(np.random.default_rng(0))
    assert measurement_problem(model, meas(0, 0, "accurate", 2, 1)) is None
    assert "z" in (measurement_problem(model, meas(0, 0, "accurate", 3, 0)) or "")
    assert "condition" in (measurement_problem(model, meas(0, 0, "wide", 0, 2)) or "")
    scratch = fuse_all(model, [meas(0, 0, "accurate", 9, 0)])
    assert scratch == {}


def test_conflicting_condition_is_counted_and_the_first_kept() -> None:
    model = random_model(np.random.default_rng(5))
    b = TargetBelief.from_prior(model.prior)
    b.add(model, meas(0, 0, "wide", 0, 1))
    b.add(model, meas(1, 0, "accurate", 0, 0))
    assert b.condition == 1 and b.conflicts == 1
    np.testing.assert_allclose(b.belief, brute_posterior(model, [meas(0, 0, "wide", 0, 1),
                                                                 meas(1, 0, "accurate", 0, 0)]))


def test_top_is_the_largest_posterior_and_follows_every_fusion() -> None:
    """``top`` (what τ is checked against) is max_x b(x) of the current belief, before any read of
    the belief, after a fusion, and after a duplicate that changes nothing."""
    rng = np.random.default_rng(9)
    model = random_model(rng)
    b = TargetBelief.from_prior(model.prior)
    assert b.top == float(b.belief.max()) == pytest.approx(float(model.prior.max()), abs=1e-12)
    for seq in range(12):
        fused = b.add(model, meas(seq % 9, 1, "accurate" if seq % 2 else "wide", int(rng.integers(3)), 0))
        assert b.top == float(b.belief.max()) and fused == (seq < 9)
    assert b.top != pytest.approx(float(model.prior.max()), abs=1e-6)  # it moved off the prior's value

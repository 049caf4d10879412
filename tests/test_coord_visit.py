"""The value of a visit seeing both sensors (coordinator/visit.py): (V5)–(V8) against enumeration over the
true class, λ and every ordered outcome through the coordinator's own fusion, and against Monte Carlo
draws of (x, λ) conditioned on a survey; the route model (V1)–(V3) in analytic cases."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from hysense.coordinator import visit
from hysense.coordinator.fusion import TargetBelief
from hysense.runtime.messages import Measurement
from hysense.runtime.scenario import load_scenario
from hysense.runtime.sensor_model import SensorModel

SURVEY = str(Path(__file__).resolve().parents[1] / "scenarios" / "survey.toml")
SM = SensorModel.from_cfg(load_scenario(SURVEY, seed=0).sensor_model)
ACC, WIDE = SM.table("accurate"), SM.table("wide")
PRIOR = np.full(3, 1 / 3)


def _fused(survey: tuple[int, ...], condition_known: int | None, readings: list[tuple[str, int]], lam: int
           ) -> np.ndarray:
    """The coordinator's belief after ``readings`` (sensor, z), all under λ = ``lam``, from the prior and
    the survey (λ known a priori or not)."""
    b = TargetBelief.from_prior(PRIOR, survey, condition_known, SM)
    for i, (s, z) in enumerate(readings):
        b.add(SM, Measurement(id=(0, i), robot=0, target=0, sensor=s, z=z, condition=lam, k=i, t=float(i)))
    return np.asarray(b.belief)


def _truth_weights(survey: tuple[int, ...], condition_known: int | None) -> dict[tuple[int, int], float]:
    """p(x, λ | survey) by direct products (λ fixed when known)."""
    w = {}
    for x in range(3):
        for lam in range(SM.n_conditions):
            if condition_known is not None and lam != condition_known:
                continue
            p = PRIOR[x] * (SM.cond_prior[lam] if condition_known is None else 1.0)
            for z in survey:
                p *= WIDE[lam, x, z]
            w[(x, lam)] = p
    tot = sum(w.values())
    return {k: v / tot for k, v in w.items()}


def _brute(survey, condition_known, n_acc, n_wide, tau, wrong_cost):
    """(P(max b ≥ τ on the true class), P(max b ≥ τ on a wrong class), E[H(b')]) by enumeration of the
    true (x, λ) and every ordered sequence of readings, each fused by coordinator.fusion."""
    conf = wrong = ent = 0.0
    for (x, lam), pxl in _truth_weights(survey, condition_known).items():
        for za in itertools.product(range(3), repeat=n_acc):
            for zw in itertools.product(range(3), repeat=n_wide):
                p = pxl * np.prod([ACC[lam, x, z] for z in za]) * np.prod([WIDE[lam, x, z] for z in zw])
                b = _fused(survey, condition_known, [("accurate", z) for z in za] + [("wide", z) for z in zw], lam)
                top = b.max()
                ent += p * float(-(b * np.log2(b)).sum())
                if top >= tau:
                    if int(np.argmax(b)) == x:
                        conf += p
                    else:
                        wrong += p
    return conf, wrong, ent


def _lam_view(survey, condition_known):
    if condition_known is None:
        return visit.condition_posterior(PRIOR, WIDE, survey, SM.cond_prior)
    return visit.known_condition(_fused(survey, condition_known, [], condition_known), condition_known,
                                 SM.n_conditions)


@pytest.mark.parametrize("survey,known", [((), None), ((1, 1, 0), None), ((2, 2, 2, 1), 0), ((0,), 1), ((1, 1), 2)])
@pytest.mark.parametrize("n_acc,n_wide", [(1, 0), (2, 1), (1, 3), (3, 0)])
def test_score_and_information_match_enumeration_over_truth_and_ordered_outcomes(survey, known, n_acc, n_wide):
    tau, wc = 0.95, 1.5
    conf, wrong, ent = _brute(survey, known, n_acc, n_wide, tau, wc)
    p_lam, b_lam = _lam_view(survey, known)
    got = visit.expected_score(p_lam, b_lam, ACC, WIDE, n_acc, n_wide, tau, wc)
    assert got == pytest.approx(conf - wc * wrong, abs=1e-9)
    b0 = _fused(survey, known, [], known if known is not None else 0) if known is not None else \
        (p_lam[:, None] * b_lam).sum(axis=0)
    h0 = float(-(b0 * np.log2(b0)).sum())
    assert visit.visit_information(p_lam, b_lam, ACC, WIDE, n_acc, n_wide) == pytest.approx(h0 - ent, abs=1e-9)
    # the mixture of the λ-conditional beliefs is the coordinator's belief before any reading
    if known is None:
        assert (p_lam[:, None] * b_lam).sum(axis=0) == pytest.approx(np.asarray(
            TargetBelief.from_prior(PRIOR, survey, None, SM).belief), abs=1e-12)


@pytest.mark.parametrize("survey", [(0, 0, 1), (2, 1, 0, 2)])
def test_hidden_condition_value_matches_monte_carlo_conditioned_on_the_survey(survey):
    """Draw x ~ p(x), λ ~ p(λ), a survey of the same length from the wide sensor; keep the draws whose survey
    is the given one (as a multiset: the order carries no information), then draw a visit's readings and
    fuse them with coordinator.fusion. The mean score change and entropy drop match (V8), (V6)."""
    rng = np.random.default_rng(7)
    tau, wc = 0.9, 1.0
    n_acc, n_wide = 2, 2
    want = np.bincount(np.asarray(survey), minlength=3)
    b0 = np.asarray(TargetBelief.from_prior(PRIOR, survey, None, SM).belief)
    s0 = float(visit.score_of(b0[None, :], tau, wc)[0])
    h0 = float(-(b0 * np.log2(b0)).sum())
    ds, dh = [], []
    while len(ds) < 4000:
        x = int(rng.choice(3, p=PRIOR))
        lam = int(rng.choice(SM.n_conditions, p=SM.cond_prior))
        s = rng.choice(3, size=len(survey), p=WIDE[lam, x])
        if not np.array_equal(np.bincount(s, minlength=3), want):
            continue
        za = rng.choice(3, size=n_acc, p=ACC[lam, x])
        zw = rng.choice(3, size=n_wide, p=WIDE[lam, x])
        b = _fused(survey, None, [("accurate", int(z)) for z in za] + [("wide", int(z)) for z in zw], lam)
        score = 0.0
        if b.max() >= tau:
            score = 1.0 if int(np.argmax(b)) == x else -wc
        ds.append(score - s0)
        dh.append(h0 - float(-(b * np.log2(b)).sum()))
    p_lam, b_lam = visit.condition_posterior(PRIOR, WIDE, survey, SM.cond_prior)
    for sample, value in ((ds, visit.score_gain(p_lam, b_lam, ACC, WIDE, n_acc, n_wide, tau, wc)),
                          (dh, visit.visit_information(p_lam, b_lam, ACC, WIDE, n_acc, n_wide))):
        a = np.asarray(sample)
        se = a.std(ddof=1) / np.sqrt(len(a))
        assert abs(a.mean() - value) < 4 * se + 1e-3, (a.mean(), value, se)


def test_the_posterior_over_lambda_differs_from_the_prior_and_moves_the_value():
    """A survey that agrees with itself is likelier under good ground (the wide sensor is sharper there)."""
    p_lam, _ = visit.condition_posterior(PRIOR, WIDE, (1, 1, 1, 1, 1, 1), SM.cond_prior)
    assert p_lam[0] > SM.cond_prior[0] + 0.05
    assert p_lam.sum() == pytest.approx(1.0)


def test_wide_readings_of_a_visit_add_information_and_help_reach_tau():
    """With λ known good, two accurate readings with the wide ones of the route are worth more than without."""
    p_lam, b_lam = visit.known_condition(PRIOR, 0, SM.n_conditions)
    with_wide = visit.visit_information(p_lam, b_lam, ACC, WIDE, 1, 4)
    assert with_wide > visit.visit_information(p_lam, b_lam, ACC, WIDE, 1, 0)
    # one good accurate reading from the uniform prior reaches 0.939 < 0.95: no gain; two reach τ
    assert visit.score_gain(p_lam, b_lam, ACC, WIDE, 1, 0, 0.95, 1.0) == pytest.approx(0.0)
    assert visit.score_gain(p_lam, b_lam, ACC, WIDE, 2, 0, 0.95, 1.0) > 0.5
    # a buried target cannot reach τ in three readings: nothing to gain
    p_b, b_b = visit.known_condition(PRIOR, 2, SM.n_conditions)
    assert visit.score_gain(p_b, b_b, ACC, WIDE, 3, 4, 0.95, 1.0) == pytest.approx(0.0)


def test_route_model():
    vm = visit.VisitModel.of(wide_range=10.0, wide_interval=1.0, wide_baseline=1.5, acc_interval=1.0,
                             acc_baseline=1.5, v_max=1.0, reach=4.0)
    assert vm.wide_step == 1.5 and vm.acc_step == 1.5
    assert vm.wide_readings(30.0, 1) == 4  # the 6 m from R_G to r_S: one every 1.5 m
    assert vm.wide_readings(5.5, 1) == 1
    assert vm.wide_readings(2.0, 1) == 0 and vm.wide_readings(2.0, 3) == 2
    assert vm.travel(2.0, 1) == 0.0 and vm.travel(10.0, 2) == pytest.approx(7.5)
    slow = visit.VisitModel.of(10.0, 1.0, 0.0, 1.0, 0.0, 0.5, 4.0)  # no viewpoint rules: speed × interval
    assert slow.wide_step == 0.5 and slow.wide_readings(30.0, 1) == 12  # capped

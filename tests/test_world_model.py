"""Sampling the sensor model (1) in the world (world/model.py): frequencies, the interval rule,
per-(robot, sensor) streams and measurement ids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chisquare

from runtime.scenario import SensorModelCfg
from runtime.sensor_model import SensorModel
from world.model import MeasurementModel

SM = SensorModel.from_cfg(SensorModelCfg())
INTERVALS = {"wide": 1.0, "accurate": 1.0}


@pytest.mark.parametrize("sensor", ["wide", "accurate"])
@pytest.mark.parametrize("x", [0, 1, 2])
def test_measurement_frequencies_match_p_z_given_x_and_lambda(sensor, x):
    n = 6000
    # many targets of true class x: each draws its own λ; every robot measures each once
    targets = {t: x for t in range(200)}
    mm = MeasurementModel(SM, seed=11, true_classes=targets, intervals=INTERVALS)
    counts = np.zeros((SM.n_conditions, SM.n_outcomes))
    for r in range(n // len(targets)):
        for t in targets:
            m = mm.measure(r, t, sensor, k=0, t=0.0)
            counts[m.condition, m.z] += 1
    for lam in range(SM.n_conditions):
        expected = SM.table(sensor)[lam, x] * counts[lam].sum()
        assert counts[lam].sum() > 500
        assert chisquare(counts[lam], expected).pvalue > 1e-3
    # and a wrong table is rejected by the same test (it has the power to fail)
    wrong = SM.table(sensor)[0, (x + 1) % 3] * counts[0].sum()
    assert chisquare(counts[0], wrong).pvalue < 1e-6


def test_conditions_are_drawn_once_per_target_from_the_prior():
    targets = {t: 0 for t in range(3000)}
    mm = MeasurementModel(SM, seed=5, true_classes=targets, intervals=INTERVALS)
    lam = np.array([mm.conditions[t] for t in targets])
    counts = np.bincount(lam, minlength=SM.n_conditions)
    assert chisquare(counts, SM.cond_prior * len(lam)).pvalue > 1e-3
    # every measurement of a target carries that target's λ
    for r in range(5):
        assert mm.measure(r, 17, "wide", 0, 0.0).condition == mm.conditions[17]
    # the same seed gives the same conditions; adding targets leaves the others' unchanged
    more = MeasurementModel(SM, seed=5, true_classes={t: 0 for t in range(4000)}, intervals=INTERVALS)
    assert all(more.conditions[t] == mm.conditions[t] for t in targets)


def test_at_most_one_measurement_per_robot_target_sensor_per_interval():
    mm = MeasurementModel(SM, seed=1, true_classes={0: 1, 1: 2}, intervals={"wide": 1.0, "accurate": 2.0})
    dt = 0.1
    got = {"wide": [], "accurate": []}
    for k in range(60):
        for s in ("wide", "accurate"):
            m = mm.measure(0, 0, s, k, k * dt)
            if m is not None:
                got[s].append(k)
    assert got["wide"] == list(range(0, 60, 10))
    assert got["accurate"] == list(range(0, 60, 20))
    # the interval is per (robot, target, sensor): another target or robot is not held back
    assert mm.measure(0, 1, "wide", 59, 5.9) is not None
    assert mm.measure(1, 0, "wide", 59, 5.9) is not None


def test_streams_are_per_robot_and_sensor():
    def zs(n_robots: int, order: list[int], robot: int, sensor: str) -> list[int]:
        mm = MeasurementModel(SM, seed=3, true_classes={0: 1}, intervals={"wide": 0.0, "accurate": 0.0})
        out = []
        for k in range(50):
            for r in order[:n_robots]:
                for s in ("accurate", "wide"):
                    m = mm.measure(r, 0, s, k, float(k))
                    if r == robot and s == sensor:
                        out.append(m.z)
        return out

    base = zs(2, [0, 1], 1, "wide")
    assert zs(6, [5, 4, 3, 2, 1, 0], 1, "wide") == base  # more robots, another order: same stream
    assert zs(2, [0, 1], 1, "accurate") != base
    assert zs(2, [0, 1], 0, "wide") != base
    other_seed = MeasurementModel(SM, seed=4, true_classes={0: 1}, intervals={"wide": 0.0, "accurate": 0.0})
    assert [other_seed.measure(1, 0, "wide", k, float(k)).z for k in range(50)] != base


def test_measurement_ids_count_per_robot_and_fields_are_consistent():
    mm = MeasurementModel(SM, seed=2, true_classes={4: 2, 9: 0}, intervals={"wide": 0.0, "accurate": 0.0})
    ms = [mm.measure(r, t, s, 7, 0.7) for r in (0, 1) for t in (4, 9) for s in ("wide", "accurate")]
    assert [m.id for m in ms] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 2), (1, 3)]
    assert all(m.k == 7 and m.t == 0.7 and m.robot == m.id[0] for m in ms)
    assert mm.counts == {"wide": 4, "accurate": 4}
    assert mm.measure(0, 4, "wide", 8, 0.8).id == (0, 4)

"""Sampling the sensor model (1) in the world (world/model.py): frequencies, the interval rule,
per-(robot, sensor) streams and measurement ids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chisquare

from hysense.runtime.sections import SensorModelCfg
from hysense.runtime.sensor_model import SensorModel
from hysense.world.model import MeasurementModel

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


# ------------------------------------------------------------------ the viewpoint rules against a replay


def replay_counted(events: list[tuple[int, int, str, float, tuple[float, float]]], intervals: dict[str, float],
                   baselines: dict[str, float]) -> list[bool]:
    """Brute force: for each offered reading (robot, target, sensor, t, xy), scan every earlier one from
    the start for the last one of the same (robot, target, sensor) that counted, and count this one iff
    no such reading exists, or it is at least the interval older and at least the baseline away."""
    out: list[bool] = []
    for i, (r, j, s, t, xy) in enumerate(events):
        last = None
        for e, ok in zip(events[:i], out, strict=True):
            if ok and e[:3] == (r, j, s):
                last = e
        if last is None:
            out.append(True)
            continue
        far = np.hypot(xy[0] - last[4][0], xy[1] - last[4][1]) >= baselines[s] - 1e-9
        out.append(t - last[3] >= intervals[s] - 1e-9 and (baselines[s] <= 0 or far))
    return out


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("wide_base", [0.0, 0.7, 2.0])
def test_viewpoint_rules_match_a_brute_force_replay(seed, wide_base):
    """Random walks of 3 robots past 3 targets, both sensors offered at random ticks: the world counts
    exactly the readings the replay counts, per (robot, target, sensor)."""
    rng = np.random.default_rng(seed)
    intervals = {"wide": 1.0, "accurate": 1.5}
    baselines = {"wide": wide_base, "accurate": 1.5}
    mm = MeasurementModel(SM, seed=seed, true_classes={0: 0, 1: 1, 2: 2}, intervals=intervals,
                          min_baseline=baselines["accurate"], wide_baseline=wide_base)
    pos = rng.uniform(0, 5, size=(3, 2))
    events = []
    for k in range(300):
        pos = pos + rng.normal(0, 0.25, size=pos.shape) * (rng.random((3, 1)) < 0.6)  # some robots idle
        for r in range(3):
            for j in range(3):
                for s in ("wide", "accurate"):
                    if rng.random() < 0.5:
                        events.append((r, j, s, 0.1 * k, (float(pos[r, 0]), float(pos[r, 1]))))
    got = [mm.measure(r, j, s, int(round(t * 10)), t, xy) is not None for r, j, s, t, xy in events]
    want = replay_counted(events, intervals, baselines)
    assert got == want
    wide = [g for g, e in zip(got, events, strict=True) if e[2] == "wide"]
    assert 0 < sum(wide) < len(wide)  # the rules both let readings through and hold some back
    if wide_base > 0:  # and the rule binds: fewer wide readings than the interval alone allows
        plain = MeasurementModel(SM, seed=seed, true_classes={0: 0, 1: 1, 2: 2}, intervals=intervals,
                                 min_baseline=1.5)
        n_plain = sum(plain.measure(r, j, s, 0, t, xy) is not None for r, j, s, t, xy in events if s == "wide")
        assert sum(wide) < n_plain


def test_wide_viewpoint_rule_off_keeps_the_interval_rule_alone():
    """wide.min_baseline = 0 (paper.toml): a robot standing still reads a target once per interval."""
    mm = MeasurementModel(SM, seed=1, true_classes={0: 1}, intervals=INTERVALS, min_baseline=1.5)
    assert all(mm.measure(0, 0, "wide", i, float(i), (2.0, 2.0)) is not None for i in range(5))
    ruled = MeasurementModel(SM, seed=1, true_classes={0: 1}, intervals=INTERVALS, wide_baseline=1.0)
    assert [ruled.measure(0, 0, "wide", i, float(i), (2.0 + 0.4 * i, 2.0)) is not None for i in range(6)] == \
        [True, False, False, True, False, False]

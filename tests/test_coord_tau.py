"""Policy info-tau (coordinator/tau.py, assign.assign_info_tau): its expected gains against brute-force
enumeration of the true class and every ordered outcome, its greedy rule on hand-made cases, and the
coordinator running it deterministically."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from hysense.coordinator import assign as asg
from hysense.coordinator.core import Coordinator
from hysense.coordinator.fusion import TargetBelief
from hysense.runtime.messages import Measurement, Report
from hysense.runtime.scenario import load_scenario

SURVEY = Path(__file__).resolve().parents[1] / "scenarios" / "survey.toml"


def _scenario(seed: int, **over):  # noqa: ANN003, ANN202 - test helper
    sc = load_scenario(SURVEY, seed=seed, overrides=[f"{k}={v}" for k, v in over.items()]).public()
    return dataclasses.replace(sc, mission=dataclasses.replace(sc.mission, policy="info-tau"))


def _report(robot: int, k: int, pose: tuple[float, float, float], ms: list[Measurement] = ()) -> Report:  # type: ignore[assignment]
    return Report(k=k, robot=robot, incarnation=1, pose=pose, vel=(0.0, 0.0), mode="explore",  # type: ignore[arg-type]
                  distance=0.0, new_obstacles=[], new_targets=[], measurements=list(ms))


def _brute_gain(c: Coordinator, tid: int, n: int, w: int) -> float:
    """E[score after n accurate and w wide readings] − score now, by enumeration of the true (x, λ) under
    the target's starting knowledge and every ordered outcome, each fused by coordinator.fusion; score
    +1 for max b ≥ τ on the true class, −wrong_cost on another."""
    model, tau, wc = c.model, c.tau.tau, c.tau.wrong_cost
    wide = model.table("wide")
    rec = c.reg.targets[tid].belief
    prior = np.asarray(rec.prior)
    lams = [rec.condition] if rec.condition is not None else list(range(model.n_conditions))
    joint = {}
    for x in range(model.n_classes):
        for lam in lams:
            p = prior[x] * (1.0 if rec.condition is not None else model.cond_prior[lam])
            for z in rec.survey:
                p *= wide[lam, x, z]
            joint[(x, lam)] = p
    tot = sum(joint.values())
    b0 = np.asarray(rec.belief)
    now = 0.0 if b0.max() < tau else b0.max() - wc * (1 - b0.max())
    exp = 0.0
    for (x, lam), pxl in joint.items():
        for seq in itertools.product(range(3), repeat=n + w):
            sensors = ["accurate"] * n + ["wide"] * w
            p = pxl / tot
            b = TargetBelief.from_prior(prior, rec.survey, rec.condition, model)
            for i, (s, z) in enumerate(zip(sensors, seq, strict=True)):
                p *= model.table(s)[lam, x, z]
                b.add(model, Measurement(id=(0, i), robot=0, target=tid, sensor=s, z=z,  # type: ignore[arg-type]
                                         condition=lam, k=0, t=0.0))
            top = b.belief.max()
            if top >= tau:
                exp += p * (1.0 if int(np.argmax(b.belief)) == x else -wc)
    return exp - now


@pytest.mark.parametrize("conditions", ["known", "hidden"])
def test_info_tau_gains_match_brute_force_enumeration(conditions):
    c = Coordinator(_scenario(3, **{"prior.conditions": f'"{conditions}"'}), incarnation=1)
    tids = sorted(c.reg.targets)[:6]
    checked = 0
    for tid in tids:
        for n, w in [(1, 0), (2, 0), (1, 2), (2, 2), (3, 1)]:
            assert c.tau.gain(tid, n, w) == pytest.approx(_brute_gain(c, tid, n, w), abs=1e-9)
            checked += c.tau.gain(tid, n, w) != 0.0
    assert checked > 5  # not all zeros: the comparison means something


def test_greedy_rule_rate_joins_and_fallback():
    # target 0: worth 0.8 from one reading, 0.9 from two; target 1: worth nothing (hopeless)
    g = {(0, 1): 0.8, (0, 2): 0.9, (0, 3): 0.9, (1, 1): 0.0, (1, 2): 0.0, (1, 3): 0.0}

    def gain(j: int, n: int, w: int) -> float:
        return 0.0 if n == 0 else g[(j, min(n, 3))]

    wide = np.zeros((2, 2, 4), dtype=int)
    travel = np.array([[[0, 2.0, 3.5, 5.0], [0, 1.0, 2.5, 4.0]],
                       [[0, 8.0, 9.5, 11.0], [0, 1.0, 2.5, 4.0]]])
    fb = np.array([[0.1, 0.2], [0.1, 0.3]])
    # robot 0's best rate is one reading of target 0 (0.8 / 4); then robot 1's best is to add a reading to
    # it, (0.9 − 0.8) / (8 + 2), since target 1 is worth nothing
    out = asg.assign_info_tau([0, 1], [10, 11], gain, wide, travel, offset=2.0, fallback=lambda: fb)
    assert out[0] == [10]
    assert out[1] == [10]  # its reading adds 0.9 − 0.8 > 0 at a rate above zero: both pay
    # nothing to add (two readings worth no more than one): robot 1 is not sent to target 0, but falls back
    g[(0, 2)] = g[(0, 3)] = 0.8
    out = asg.assign_info_tau([0, 1], [10, 11], gain, wide, travel, offset=2.0, fallback=lambda: fb)
    assert out == {0: [10], 1: [11]}
    # no fallback: the robot is left free (it explores)
    assert asg.assign_info_tau([0, 1], [10, 11], gain, wide, travel, offset=2.0) == {0: [10], 1: []}
    # the nearer robot takes the target
    travel2 = travel[::-1].copy()
    assert asg.assign_info_tau([0, 1], [10, 11], gain, wide, travel2, offset=2.0)[1] == [10]


def test_coordinator_runs_info_tau_deterministically():
    a, b = (Coordinator(_scenario(1), incarnation=1) for _ in range(2))
    for c in (a, b):
        for r in range(3):
            c.on_robot_joined(r, 1)
            c.on_report(_report(r, 0, (10.0 + 12 * r, 25.0, 0.0)))
    first = a.update_assignments()
    assert first == b.update_assignments()
    primaries = [v[0] for v in first.values()]
    assert len(primaries) == 3 and len(set(primaries)) == 3  # at the start no target is worth two robots
    held = [t for v in first.values() for t in v]
    assert len(set(held)) == len(held)  # the others worth reading go to one robot each (tau_secondary)
    assert len(held) > 3
    one = Coordinator(_scenario(1, **{"coordinator.tau_secondary": "false"}), incarnation=1)
    for r in range(3):
        one.on_robot_joined(r, 1)
        one.on_report(_report(r, 0, (10.0 + 12 * r, 25.0, 0.0)))
    assert {r: v[:1] for r, v in first.items()} == one.update_assignments()
    # the plan's V is info-tau's, not the paper's: the best expected score rise per accurate reading
    plan = a.make_plan(1)
    for pt in plan.targets:
        assert pt.value == pytest.approx(a.tau.plan_value(pt.id))

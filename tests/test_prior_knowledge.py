"""Issue 15's pieces on their own: the info-flat ablation, the paper's stopping rule, the viewpoint rule
of the accurate sensor, the seeded survey and the starting beliefs it gives, W0 and W1."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from hysense.agents import policies
from hysense.agents.value import exploit_key
from hysense.coordinator import assign as asg
from hysense.coordinator.core import Coordinator
from hysense.coordinator.fusion import TargetBelief
from hysense.launch.score import starting_beliefs, w_count
from hysense.runtime import prior as pk
from hysense.runtime.messages import Measurement, Report
from hysense.runtime.scenario import build_scenario, load_scenario, read_raw
from hysense.runtime.sensor_model import SensorModel
from hysense.world.model import MeasurementModel

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
SURVEY = ROOT / "scenarios" / "survey.toml"


def meas(robot: int, seq: int, target: int, z: int, sensor: str = "accurate", cond: int = 0, k: int = 0
         ) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=target, sensor=sensor, z=z,  # type: ignore[arg-type]
                       condition=cond, k=k, t=k * 0.1)


def report(robot: int, k: int, pose: tuple[float, float, float], ms: list[Measurement] = ()) -> Report:  # type: ignore[assignment]
    return Report(k=k, robot=robot, incarnation=1, pose=pose, vel=(0.0, 0.0), mode="explore",  # type: ignore[arg-type]
                  distance=0.0, new_obstacles=[], new_targets=[], measurements=list(ms))


def with_mission(sc, **kw):  # noqa: ANN001, ANN201 - test helper
    return dataclasses.replace(sc, mission=dataclasses.replace(sc.mission, **kw))


# ------------------------------------------------------------------ info-flat: V ≡ const everywhere


def test_info_flat_orders_samples_as_with_v_equal_to_one() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        n_t, n = int(rng.integers(1, 5)), 30
        v = rng.uniform(0.01, 1.5, n_t)  # the plan's information values: wildly different
        rho_i, rho_t = rng.uniform(0.5, 8, n), rng.uniform(0, 20, (n_t, n))
        flat = np.array([policies.target_value("info-flat", x) for x in v])
        ones = np.ones(n_t)
        k = {"k1": 1.0, "k2": 0.3, "e": 25.0, "f": 16.0}
        assert np.array_equal(np.argsort(exploit_key(rho_i, rho_t, flat, **k), kind="stable"),
                              np.argsort(exploit_key(rho_i, rho_t, ones, **k), kind="stable"))
        info = np.array([policies.target_value("info", x) for x in v])
        assert np.array_equal(info, v)  # the paper's method does use V


def test_info_flat_assignment_ignores_the_information_value() -> None:
    sc = with_mission(load_scenario(PAPER, seed=0).public(), policy="info-flat")
    c = Coordinator(sc, incarnation=1)
    poses = {0: (4.0, 2.0, 0.0), 1: (45.0, 6.0, 0.0), 2: (20.0, 40.0, 0.0)}
    for r, p in poses.items():
        c.on_robot_joined(r, 1)
        c.on_report(report(r, 0, p))
    first = c.update_assignments()
    cands = c.reg.candidates()
    dist = asg.distance_matrix(np.array([p[:2] for p in poses.values()]), [c.reg.targets[j].polygon for j in cands])
    assert first == asg.assign_paper(list(poses), cands, dist, np.ones(len(cands)), sc.coordinator.beta)
    # readings that change V a lot (but classify nothing) change no decision of info-flat
    before = {j: c.view(j).value for j in cands}
    ms = [meas(0, i, j, z=1, cond=1, k=1) for i, j in enumerate(cands[:6])]
    for r, p in poses.items():
        c.on_report(report(r, 1, p, ms if r == 0 else []))
    after = {j: c.view(j).value for j in cands}
    assert any(abs(after[j] - before[j]) > 0.1 for j in cands) and not c.reg.classified()
    assert c.update_assignments() == first


# ------------------------------------------------------------------ the paper's stopping rule


@pytest.mark.parametrize("stop", ["measured", "classified"])
def test_the_mission_stops_when_the_goal_number_of_targets_is_measured(stop: str) -> None:
    sc = load_scenario(PAPER, seed=0).public()
    sc = dataclasses.replace(with_mission(sc, stop=stop), coordinator=dataclasses.replace(sc.coordinator, goal=3))
    c = Coordinator(sc, incarnation=1)
    c.on_robot_joined(0, 1)
    script = {1: [meas(0, 0, 4, 0, k=1)], 2: [meas(0, 1, 4, 1, k=2)], 3: [meas(0, 2, 7, 2, k=3)],
              4: [meas(0, 3, 9, 0, "wide", k=4)], 5: [], 6: [meas(0, 4, 9, 1, k=6)], 7: [meas(0, 5, 2, 1, k=7)]}
    ends = {}
    for k, ms in script.items():
        c.on_report(report(0, k, (10.0, 10.0, 0.0), ms))
        c.make_plan(k)
        d = c.done(k)
        if d is not None and not ends:
            ends = {"k": d.k, "reason": d.reason, "measured": d.measured}
    if stop == "measured":  # targets 4 (twice: counts once), 7, then 9's wide reading does not count, its accurate does
        assert ends == {"k": 6, "reason": "goal", "measured": 3}
    else:  # one or two readings of a target classify nothing at τ = 0.95
        assert ends == {} and len(c.reg.measured()) == 4


# ------------------------------------------------------------------ the accurate sensor's viewpoint rule


def test_min_baseline_suppresses_readings_until_the_robot_has_moved() -> None:
    sm = SensorModel.from_cfg(load_scenario(PAPER, seed=0).sensor_model)
    mm = MeasurementModel(sm, 3, {5: 1}, {"wide": 1.0, "accurate": 1.0}, {5: 0}, min_baseline=2.0)
    took = []
    path = [(0.0, 0.0), (0.5, 0.0), (1.2, 0.0), (1.9, 0.5), (2.1, 0.0), (2.6, 0.0), (4.2, 0.1), (4.3, 0.1)]
    for i, xy in enumerate(path):
        t = 1.0 * i  # the interval rule alone would allow every one of these
        took.append(mm.measure(0, 5, "accurate", i, t, xy) is not None)
    # from (0, 0): (2.1, 0) is the first point 2 m away; from there (4.2, 0.1) is
    assert took == [True, False, False, False, True, False, True, False]
    # the wide sensor and other robots keep their own rules
    assert all(mm.measure(0, 5, "wide", i, float(i), (0.0, 0.0)) is not None for i in range(3))
    assert mm.measure(1, 5, "accurate", 9, 9.0, (4.3, 0.1)) is not None
    # min_baseline = 0 is today's rule: the interval alone
    plain = MeasurementModel(sm, 3, {5: 1}, {"wide": 1.0, "accurate": 1.0}, {5: 0})
    assert all(plain.measure(0, 5, "accurate", i, float(i), (0.0, 0.0)) is not None for i in range(4))


# ------------------------------------------------------------------ the survey and the starting beliefs


def test_the_same_seed_gives_the_same_survey_for_every_policy() -> None:
    a = load_scenario(SURVEY, seed=3)
    b = load_scenario(SURVEY, seed=3, overrides=['mission.policy="greedy-nearest"', 'mission.stop="classified"'])
    c = load_scenario(SURVEY, seed=4)
    sa = [(t.survey, t.condition) for t in a.targets]
    assert sa == [(t.survey, t.condition) for t in b.targets]
    assert sa != [(t.survey, t.condition) for t in c.targets]
    assert all(0 <= len(t.survey) <= 8 for t in a.targets) and all(t.condition_known for t in a.targets)
    assert starting_beliefs(a) == starting_beliefs(b)
    # the public view carries the survey and the known conditions, never the classes
    pub = a.public()
    assert [(t.survey, t.condition) for t in pub.targets] == sa and all(t.true_class is None for t in pub.targets)


def test_survey_readings_follow_the_wide_sensor_model() -> None:
    sm = SensorModel.from_cfg(load_scenario(SURVEY, seed=0).sensor_model)
    wide = sm.table("wide")
    for lam, x in ((0, 1), (2, 0)):
        zs = [z for j in range(3000) for z in pk.draw_survey(wide, x, lam, (4, 4), 11, j)]
        freq = np.bincount(zs, minlength=3) / len(zs)
        assert np.allclose(freq, wide[lam, x], atol=0.015)  # 12,000 draws: sd ≈ 0.005
    counts = [len(pk.draw_survey(wide, 0, 0, (0, 8), 11, j)) for j in range(4000)]
    assert set(counts) == set(range(9)) and abs(np.mean(counts) - 4.0) < 0.15


def test_the_starting_belief_is_exact_bayes_and_is_re_evaluated_once_lambda_is_seen() -> None:
    sm = SensorModel.from_cfg(load_scenario(SURVEY, seed=0).sensor_model)
    wide, cp = sm.table("wide"), sm.cond_prior
    survey = (1, 1, 0, 1, 2)
    # hidden λ: the readings share one λ, so the factor is Σ_λ p(λ) Π_i p(z_i | x, λ) (brute force)
    brute = np.array([sum(cp[lam] * np.prod([wide[lam, x, z] for z in survey]) for lam in range(len(cp)))
                      for x in range(3)])
    got = pk.survey_log_likelihood(wide, survey, None, cp)
    assert np.allclose(np.exp(got), brute, rtol=1e-12)
    b0 = pk.starting_belief(sm.prior, wide, survey, None, cp)
    assert np.allclose(b0, sm.prior * brute / (sm.prior * brute).sum())
    # known λ: the plain product
    assert np.allclose(np.exp(pk.survey_log_likelihood(wide, survey, 2, cp)),
                       [np.prod([wide[2, x, z] for z in survey]) for x in range(3)])
    # a belief started with λ hidden and then given a measurement under λ = 1 equals one started with λ = 1
    hidden = TargetBelief.from_prior(sm.prior, survey, None, sm)
    known = TargetBelief.from_prior(sm.prior, survey, 1, sm)
    m = meas(0, 0, 3, 2, "accurate", cond=1)
    hidden.add(sm, m)
    known.add(sm, m)
    assert np.allclose(hidden.belief, known.belief, atol=1e-12)
    with pytest.raises(ValueError):
        TargetBelief.from_prior(sm.prior, survey)  # a survey needs the model


def test_w0_counts_the_targets_the_survey_classified() -> None:
    raw = read_raw(PAPER)
    raw["targets"][0].update({"class": "clutter", "condition": "good", "survey": [0] * 14})  # settled, right
    raw["targets"][1].update({"class": "clutter", "condition": "good", "survey": [1] * 14})  # settled, wrong
    raw["targets"][2].update({"class": "mine_b", "prior": [0.1, 0.2, 0.7]})  # a prior that leans the right way
    sc = build_scenario(raw, "test", seed=0)
    truth = {t.id: int(t.true_class) for t in sc.targets}  # type: ignore[arg-type]
    start = starting_beliefs(sc)
    assert max(start[0]) > 0.95 and max(start[1]) > 0.95 and start[2] == pytest.approx([0.1, 0.2, 0.7])
    assert w_count(start, truth, sc.coordinator.tau) == 1  # classified with "classified": only target 0
    uniform_right = sum(1 for t in sc.targets[3:] if pk.map_class(start[t.id]) == truth[t.id])
    assert uniform_right == 0  # a uniform belief has no unique MAP class
    assert w_count(start, truth, None) == 2  # "measured": the MAP class counts, with no τ: targets 0 and 2
    # the coordinator starts from the same beliefs, and counts the survey's classifications
    c = Coordinator(sc.public(), incarnation=1)
    assert c.reg.classified() == [0, 1]
    assert np.allclose(c.reg.belief(2), [0.1, 0.2, 0.7]) and c.reg.targets[0].belief.condition == 0
    # targets unknown a priori start at the model's prior, whatever the file says of them
    sc_none = build_scenario({**raw, "prior": {"targets": "none"}}, "test", seed=0)
    assert all(b == pytest.approx(list(sc.sensor_model.prior)) for b in starting_beliefs(sc_none).values())


# ------------------------------------------------------------------ info-gain (ours)


def test_info_gain_takes_information_per_metre_and_skips_worthless_trips() -> None:
    robots, targets = [0, 1], [10, 11, 12]
    dist = np.array([[2.0, 10.0, 4.0],
                     [9.0, 3.0, 30.0]])
    sv = np.array([[0.2, 0.1], [0.9, 0.5], [0.01, 0.0]])  # target 12 is almost worthless
    a = asg.assign_info_gain(robots, targets, dist, sv, v_min=0.05, offset=2.0)
    # robot 1: 0.9 / 5 = 0.18 per m on target 11; robot 0: 0.2 / 4 = 0.05 on 10, 0.9 / 12 = 0.075 on 11
    # (taken), 11's second reading 0.5 / 12 ≈ 0.042 < 0.05: target 10
    assert a == {0: [10], 1: [11]}
    # brute force over every one-target-per-robot choice: the greedy pairs are the best per-metre pairs here
    best = max(itertools.product(range(3), repeat=2),
               key=lambda p: sum(sv[j, sum(1 for q in p[:i] if q == j)] / (dist[i, j] + 2.0) for i, j in enumerate(p)))
    assert [targets[j] for j in best] == [a[0][0], a[1][0]]
    # nothing worth v_min: every robot explores, or ends the mission at the least cost when told what it needs
    assert asg.assign_info_gain(robots, targets, dist, sv * 0.01, v_min=0.05, offset=2.0) == {0: [], 1: []}
    assert asg.assign_info_gain(robots, targets, dist, sv * 0.01, v_min=0.05, offset=2.0,
                                needed=[11, 12]) == {0: [12], 1: [11]}
    assert asg.assign_info_gain(robots, targets, dist, sv, v_min=0.05, offset=2.0, needed=[12]) == a  # all busy
    # one valuable target: the second robot joins it for its second reading rather than a worthless one
    a2 = asg.assign_info_gain(robots, [11, 12], dist[:, 1:], sv[1:], v_min=0.05, offset=2.0)
    assert a2 == {0: [11], 1: [11]}


def test_greedy_nearest_chases_unmeasured_targets_under_the_measured_rule() -> None:
    base = load_scenario(PAPER, seed=0).public()
    picks = {}
    for stop in ("measured", "classified"):
        c = Coordinator(with_mission(base, policy="greedy-nearest", stop=stop), incarnation=1)
        c.on_robot_joined(0, 1)
        c.on_report(report(0, 0, (4.0, 2.0, 0.0), [meas(0, 0, 0, 0, k=0)]))  # target 0 (at 4, 4): measured once
        picks[stop] = c.update_assignments()[0]
    assert picks["classified"] == [0]  # unclassified: still the nearest
    assert picks["measured"] != [0] and len(picks["measured"]) == 1  # already counted: the next nearest instead


def test_classification_gain_is_the_expected_rise_of_a_correct_map_class() -> None:
    from hysense.coordinator import info

    sm = SensorModel.from_cfg(load_scenario(SURVEY, seed=0).sensor_model)
    acc = sm.table("accurate")
    rng = np.random.default_rng(1)
    for b, lam in (([1 / 3, 1 / 3, 1 / 3], 0), ([0.6, 0.3, 0.1], 1), ([0.5, 0.25, 0.25], 2), ([0.05, 0.9, 0.05], 0)):
        g = info.classification_gain(np.array(b), acc, lam, sm.cond_prior)
        # Monte Carlo: x ~ b, z ~ p(z | x, λ), count the posterior's unique MAP class being x
        n, hits = 40_000, 0
        xs = rng.choice(3, size=n, p=b)
        for x in range(3):
            zs = rng.choice(3, size=int((xs == x).sum()), p=acc[lam, x])
            for z in range(3):
                post = np.array(b) * acc[lam, :, z]
                hits += int((zs == z).sum()) * int(pk.map_class(post) == x)
        now = max(b) if pk.map_class(b) is not None else 0.0
        assert g == pytest.approx(hits / n - now, abs=0.01)
    # a buried target (accurate barely above chance) whose survey leans one way: no reading can move its
    # MAP class, so it is worth nothing; in good conditions the same belief is worth a lot
    lean = np.array([0.5, 0.25, 0.25])
    assert info.classification_gain(lean, acc, 2, sm.cond_prior) == pytest.approx(0.0, abs=1e-12)
    assert info.classification_gain(lean, acc, 0, sm.cond_prior) > 0.35
    # a uniform belief counts for no class (a tie): any reading, even a buried one, breaks the tie
    u = np.full(3, 1 / 3)
    assert info.classification_gain(u, acc, 2, sm.cond_prior) == pytest.approx(0.4)
    # hidden λ: the p(λ)-average
    mix = sum(w * info.classification_gain(u, acc, lam, sm.cond_prior) for lam, w in enumerate(sm.cond_prior))
    assert info.classification_gain(u, acc, None, sm.cond_prior) == pytest.approx(mix)


def test_info_voi_trades_gain_against_distance_at_the_best_step_rate() -> None:
    robots, targets = [0], [1, 2, 3]
    g = np.array([0.9, 0.1, 0.5])
    d = np.array([[12.0, 1.0, 3.0]])
    # λ = max(0.9/14, 0.1/3, 0.5/5) = 0.1; scores 0.9 − 1.2, 0.1 − 0.1, 0.5 − 0.3: target 3
    assert asg.assign_info_voi(robots, targets, d, g, offset=2.0) == {0: [3]}
    # the far target wins once it is near enough for its gain to pay for the trip
    assert asg.assign_info_voi(robots, targets, np.array([[4.0, 1.0, 3.0]]), g, offset=2.0) == {0: [1]}
    # two robots: each target once, every robot employed while targets remain
    # (robot 1 stands 2 m from target 1: λ = 0.9 / 4; at that rate robot 0's best is its nearest target)
    two = asg.assign_info_voi([0, 1], targets, np.array([[12.0, 1.0, 3.0], [2.0, 9.0, 8.0]]), g, offset=2.0)
    assert two == {0: [2], 1: [1]}


def test_ours_keep_a_robot_on_its_target_until_it_is_read() -> None:
    sc = with_mission(load_scenario(SURVEY, seed=0).public(), policy="info-voi")
    c = Coordinator(sc, incarnation=1)
    c.on_robot_joined(0, 1)
    c.on_report(report(0, 0, (25.0, 25.0, 0.0)))
    first = c.update_assignments()[0]
    assert len(first) == 1
    (t,) = first
    # wide readings of other targets move their beliefs; the robot, farther now, stays on its target
    others = [j for j in c.reg.candidates() if j != t][:4]
    c.on_report(report(0, 1, (30.0, 20.0, 0.0), [meas(0, i, j, 1, "wide", k=1) for i, j in enumerate(others)]))
    assert c.update_assignments()[0] == [t]
    # an accurate reading of it releases the robot
    lam = sc.targets[[x.id for x in sc.targets].index(t)].condition
    c.on_report(report(0, 2, (30.0, 20.0, 0.0), [meas(0, 10, t, 0, "accurate", cond=lam, k=2)]))
    again = c.update_assignments()[0]
    assert len(again) == 1 and c._commit[0] == (again[0], c.reg.targets[again[0]].belief.n_accurate)
    assert c.reg.targets[t].belief.n_accurate == 1  # placed afresh, with the reading counted

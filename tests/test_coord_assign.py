"""Assignment rules: the paper's picks the nearest; Hungarian equals a brute-force optimum; hysteresis
stops flip-flop; random and greedy-nearest baselines."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from coordinator import assign as asg
from runtime import geometry as geo


def square(cx: float, cy: float, h: float = 0.5) -> np.ndarray:
    return geo.rect(cx - h, cy - h, cx + h, cy + h)


def test_distance_matrix_is_distance_to_the_polygon() -> None:
    d = asg.distance_matrix(np.array([[0.0, 0.0], [10.0, 10.0], [3.0, 0.0]]), [square(3, 0), square(10, 14)])
    np.testing.assert_allclose(d[:, 0], [2.5, np.hypot(6.5, 9.5), 0.0])
    np.testing.assert_allclose(d[1, 1], 3.5)


def test_paper_rule_gives_each_target_to_its_nearest_robot() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        pos = rng.uniform(0, 50, size=(3, 2))
        cents = rng.uniform(0, 50, size=(5, 2))
        d = asg.distance_matrix(pos, [square(*c) for c in cents])
        v = rng.uniform(0.1, 1.5, size=5)
        out = asg.assign_paper([0, 1, 2], [10, 11, 12, 13, 14], d, v, beta=0.02, max_per_robot=5)
        for j, t in enumerate([10, 11, 12, 13, 14]):
            owner = [r for r, ts in out.items() if t in ts]
            assert owner == [int(np.argmin(d[:, j]))]


def test_paper_rule_capacity_keeps_the_best_value_minus_distance() -> None:
    # robot 0 is nearest to all three targets; it can hold two: the best V − β·d stay, the third goes
    # to the next nearest robot
    d = np.array([[1.0, 2.0, 3.0], [20.0, 21.0, 22.0]])
    v = np.array([0.2, 1.0, 0.9])
    out = asg.assign_paper([0, 1], [5, 6, 7], d, v, beta=0.02, max_per_robot=2)
    assert sorted(out[0]) == [6, 7] and out[1] == [5]
    # and the trade-off moves with β: a large distance price lets nearness win over value
    out = asg.assign_paper([0, 1], [5, 6, 7], d, v, beta=2.0, max_per_robot=2)
    assert sorted(out[0]) == [5, 6] and out[1] == [7]


def brute_force(n_r: int, n_t: int, d: np.ndarray, sv: np.ndarray, beta: float, m: int,
                bonus: np.ndarray | None = None) -> float:
    """Best objective over every valid assignment: each robot a set of at most m distinct targets."""
    subsets = [c for k in range(m + 1) for c in itertools.combinations(range(n_t), k)]
    best = -np.inf
    b = np.zeros((n_r, n_t)) if bonus is None else bonus
    for choice in itertools.product(subsets, repeat=n_r):
        count = np.zeros(n_t, dtype=int)
        total = 0.0
        for i, ts in enumerate(choice):
            for j in ts:
                total += sv[j, count[j]] - beta * d[i, j] + b[i, j]
                count[j] += 1
        best = max(best, total)
    return best


@pytest.mark.parametrize("m", [1, 2])
def test_hungarian_matches_brute_force_optimum(m: int) -> None:
    rng = np.random.default_rng(m)
    for _ in range(60):
        n_r, n_t = int(rng.integers(1, 4)), int(rng.integers(1, 5))
        d = rng.uniform(0, 60, size=(n_r, n_t))
        v0 = rng.uniform(0.0, 1.6, size=n_t)
        sv = np.stack([v0 * f for f in (1.0, 0.6, 0.3, 0.1)], axis=1)[:, :n_r]  # diminishing returns
        beta = float(rng.choice([0.0, 0.01, 0.03]))
        robots, targets = list(range(n_r)), list(range(100, 100 + n_t))
        out = asg.assign_hungarian(robots, targets, d, sv, beta, m)
        assert all(len(ts) <= m and len(set(ts)) == len(ts) for ts in out.values())
        got = asg.assignment_utility(out, robots, targets, d, sv, beta)
        assert got == pytest.approx(brute_force(n_r, n_t, d, sv, beta, m), abs=1e-9)


def test_hungarian_never_puts_one_robot_twice_on_a_target() -> None:
    # one robot next to one very valuable target: the relaxation would count it as two robots
    d = np.array([[0.5, 40.0], [45.0, 45.0]])
    sv = np.array([[1.5, 1.4, 1.3], [0.2, 0.1, 0.05]])
    out = asg.assign_hungarian([0, 1], [1, 2], d, sv, beta=0.02, max_per_robot=2)
    assert out[0].count(1) == 1
    got = asg.assignment_utility(out, [0, 1], [1, 2], d, sv, 0.02)
    assert got == pytest.approx(brute_force(2, 2, d, sv, 0.02, 2), abs=1e-12)


def test_hungarian_sends_a_second_robot_by_marginal_information() -> None:
    # one target left, two robots: the far one joins only when the marginal information of a second
    # robot, E_z[V(b_z)], exceeds its travel cost
    d = np.array([[1.0], [30.0]])
    for second, expect in ((0.8, [[1], [1]]), (0.4, [[1], []])):
        sv = np.array([[1.0, second]])
        out = asg.assign_hungarian([0, 1], [1], d, sv, beta=0.02, max_per_robot=2)
        assert [out[0], out[1]] == expect


def test_hungarian_explores_instead_of_a_trip_worth_less_than_its_cost() -> None:
    out = asg.assign_hungarian([0], [3], np.array([[60.0]]), np.array([[1.0]]), beta=0.02, max_per_robot=1)
    assert out == {0: []}


def test_hysteresis_prevents_flip_flop() -> None:
    """Two robots between two targets, positions jittering around a tie: without hysteresis the
    assignment flips back and forth; with it, it holds."""
    rng = np.random.default_rng(3)
    targets = [0, 1]
    polys = [square(0, 0), square(20, 0)]
    sv = np.array([[1.0, 0.2], [1.0, 0.2]])
    flips = {}
    for h in (0.0, 0.05):
        current: dict[int, list[int]] = {}
        n = 0
        for _ in range(200):
            jitter = rng.normal(0, 0.3, size=2)
            pos = np.array([[10.0 + jitter[0], 1.0], [10.0 + jitter[1], -1.0]])
            d = asg.distance_matrix(pos, polys)
            out = asg.assign_hungarian([0, 1], targets, d, sv, 0.02, 1, current, h)
            if current and out != current:
                n += 1
            current = out
        flips[h] = n
    assert flips[0.0] > 20
    assert flips[0.05] == 0


def test_hysteresis_still_lets_a_clearly_better_plan_win() -> None:
    polys = [square(0, 0), square(40, 0)]
    sv = np.array([[1.0], [1.0]])
    current = {0: [1], 1: [0]}  # both on the far target: a swap saves 2 × 30 m = 1.2 bits
    d = asg.distance_matrix(np.array([[5.0, 0.0], [35.0, 0.0]]), polys)
    out = asg.assign_hungarian([0, 1], [0, 1], d, sv, 0.02, 1, current, hysteresis=0.05)
    assert out == {0: [0], 1: [1]}


def test_random_policy_is_seeded_keeps_targets_and_draws_uniformly() -> None:
    cands = [3, 5, 8, 9]
    a = asg.assign_random([0, 1], cands, {}, np.random.default_rng(7))
    b = asg.assign_random([0, 1], cands, {}, np.random.default_rng(7))
    assert a == b and a[0] != a[1]
    # kept until classified: the same candidates give the same assignment
    assert asg.assign_random([0, 1], cands, a, np.random.default_rng(99)) == a
    # a classified target (no longer a candidate) is replaced, the other robot keeps its own
    left = [t for t in cands if t != a[0][0]]
    c = asg.assign_random([0, 1], left, a, np.random.default_rng(1))
    assert c[1] == a[1] and c[0][0] in left and c[0] != a[1]
    # uniform: first draws over many seeds hit every candidate about equally often
    rng = np.random.default_rng(0)
    hits = np.zeros(len(cands))
    for _ in range(4000):
        hits[cands.index(asg.assign_random([0], cands, {}, rng)[0][0])] += 1
    assert np.all(np.abs(hits / 4000 - 0.25) < 0.03)


def test_random_policy_shares_when_robots_outnumber_targets() -> None:
    out = asg.assign_random([0, 1, 2], [4], {}, np.random.default_rng(0))
    assert out == {0: [4], 1: [4], 2: [4]}


def test_greedy_nearest_takes_the_nearest_untaken_target() -> None:
    d = np.array([[1.0, 2.0, 9.0], [1.5, 8.0, 3.0]])
    out = asg.assign_greedy_nearest([0, 1], [10, 11, 12], d)
    assert out == {0: [10], 1: [12]}
    out = asg.assign_greedy_nearest([0, 1], [10], d[:, :1])
    assert out == {0: [10], 1: [10]}


def test_no_targets_or_robots_give_empty_assignments() -> None:
    empty = np.zeros((2, 0))
    assert asg.assign_paper([0, 1], [], empty, np.zeros(0), 0.02, 2) == {0: [], 1: []}
    assert asg.assign_hungarian([0, 1], [], empty, np.zeros((0, 2)), 0.02, 2) == {0: [], 1: []}
    assert asg.assign_greedy_nearest([0, 1], [], empty) == {0: [], 1: []}
    assert asg.assign_random([], [1], {}, np.random.default_rng(0)) == {}

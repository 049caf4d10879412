"""Assignment rules: the paper's picks the nearest; Hungarian equals a brute-force optimum; hysteresis
stops flip-flop; random and greedy-nearest baselines."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hysense.coordinator import assign as asg
from hysense.runtime import geometry as geo


def square(cx: float, cy: float, h: float = 0.5) -> np.ndarray:
    return geo.rect(cx - h, cy - h, cx + h, cy + h)


def test_distance_matrix_is_distance_to_the_polygon() -> None:
    d = asg.distance_matrix(np.array([[0.0, 0.0], [10.0, 10.0], [3.0, 0.0]]), [square(3, 0), square(10, 14)])
    np.testing.assert_allclose(d[:, 0], [2.5, np.hypot(6.5, 9.5), 0.0])
    np.testing.assert_allclose(d[1, 1], 3.5)


def test_distance_matrix_is_point_polygon_distance_to_the_bit() -> None:
    """All polygons of a vertex count at once give what one call per polygon gives, bit for bit (the
    assignment breaks ties on these numbers); positions inside, on and outside polygons of 3–7 sides."""
    rng = np.random.default_rng(4)
    for _ in range(40):
        polys = []
        for _ in range(int(rng.integers(1, 9))):
            n = int(rng.integers(3, 8))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            polys.append(rng.uniform(0, 40, 2) + rng.uniform(0.3, 3.0) * np.stack([np.cos(ang), np.sin(ang)], 1))
        pos = np.vstack([rng.uniform(-5, 45, (4, 2)), polys[0].mean(axis=0), polys[0][0]])
        d = asg.distance_matrix(pos, polys)
        want = np.stack([geo.point_polygon_distance(p, pos) for p in polys], axis=1)
        assert np.array_equal(d, want)
        assert d[4, 0] == 0.0 and (d[:4] > 0).any()
    assert asg.distance_matrix(np.zeros((0, 2)), [square(1, 1)]).shape == (0, 1)
    assert asg.distance_matrix(np.zeros((2, 2)), []).shape == (2, 0)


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


def test_paper_rule_without_capacity_is_nearest_robot_whatever_the_load() -> None:
    # §IV-A: "the detected targets are assigned to the nearest robotic sensor". Robot 0 is nearest to
    # all three targets: it gets all three (no limit by default), whatever V and β; brute force over
    # random instances: every target's owner is an argmin of its distance column
    d = np.array([[1.0, 2.0, 3.0], [20.0, 21.0, 22.0]])
    for beta in (0.0, 0.02, 2.0):
        out = asg.assign_paper([0, 1], [5, 6, 7], d, np.array([0.2, 1.0, 0.9]), beta=beta)
        assert sorted(out[0]) == [5, 6, 7] and out[1] == []
    rng = np.random.default_rng(1)
    for _ in range(50):
        pos = rng.uniform(0, 50, size=(3, 2))
        cents = rng.uniform(0, 50, size=(8, 2))
        d = asg.distance_matrix(pos, [square(*c) for c in cents])
        out = asg.assign_paper([0, 1, 2], list(range(8)), d, rng.uniform(0.1, 1.5, size=8), beta=0.08)
        assert sorted(t for ts in out.values() for t in ts) == list(range(8))
        for r, ts in out.items():
            for t in ts:
                assert d[r, t] == d[:, t].min()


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


def brute_stage1(n_r: int, n_t: int, d: np.ndarray, v: np.ndarray, beta: float, m: int,
                 busy: bool) -> list[list[int]]:
    """Every target to one robot or none, at most m per robot; best (robots employed if busy, then
    Σ V_j − β·d_ij) by enumeration. Returns each robot's targets."""
    best_key: tuple[int, float] = (-1, -np.inf)
    best: list[list[int]] = []
    for owner in itertools.product([None, *range(n_r)], repeat=n_t):
        held: list[list[int]] = [[] for _ in range(n_r)]
        for j, i in enumerate(owner):
            if i is not None:
                held[i].append(j)
        if any(len(h) > m for h in held):
            continue
        total = sum(v[j] - beta * d[i, j] for j, i in enumerate(owner) if i is not None)
        key = (sum(1 for h in held if h) if busy else 0, total)
        if key > best_key:
            best_key, best = key, held
    return best


def brute_stage2(held: list[list[int]], d: np.ndarray, sv: np.ndarray, beta: float) -> list[list[int]]:
    """Robots with nothing join covered targets (one each) or not; best Σ marginal − β·d."""
    n_t = sv.shape[0]
    free = [i for i, h in enumerate(held) if not h]
    covered = [j for j in range(n_t) if any(j in h for h in held)]
    base = np.array([sum(j in h for h in held) for j in range(n_t)])
    best_val, best = 0.0, [list(h) for h in held]
    for pick in itertools.product([None, *covered], repeat=len(free)):
        count = base.copy()
        total = 0.0
        ok = True
        for i, j in zip(free, pick, strict=True):
            if j is None:
                continue
            if count[j] >= sv.shape[1]:
                ok = False
                break
            total += sv[j, count[j]] - beta * d[i, j]
            count[j] += 1
        if ok and total > best_val:
            best_val = total
            best = [list(h) for h in held]
            for i, j in zip(free, pick, strict=True):
                if j is not None:
                    best[i].append(j)
    return best


@pytest.mark.parametrize("busy", [False, True])
@pytest.mark.parametrize("m", [1, 2])
def test_hungarian_matches_brute_force_optimum(m: int, busy: bool) -> None:
    rng = np.random.default_rng(m + 2 * busy)
    for _ in range(80):
        n_r, n_t = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        d = rng.uniform(0, 60, size=(n_r, n_t))
        v0 = rng.uniform(0.0, 1.6, size=n_t)
        sv = np.stack([v0 * f for f in (1.0, 0.6, 0.3, 0.1)], axis=1)  # diminishing returns
        beta = float(rng.choice([0.005, 0.01, 0.03]))  # β > 0: no ties between robots
        robots, targets = list(range(n_r)), list(range(100, 100 + n_t))
        out = asg.assign_hungarian(robots, targets, d, sv, beta, m, busy=busy)
        assert all(len(set(ts)) == len(ts) for ts in out.values())
        ref = brute_stage2(brute_stage1(n_r, n_t, d, v0, beta, m, busy), d, sv, beta)
        assert {r: sorted(out[r]) for r in robots} == {r: sorted(100 + j for j in ref[r]) for r in robots}


def test_hungarian_busy_robots_cover_targets_before_helping() -> None:
    # robot 1 is nearer to the valuable target 1 than to target 2: when busy, it still takes target 2
    # (nobody has it), otherwise it helps on target 1 (a second robot there is worth more)
    d = np.array([[0.5, 50.0], [5.0, 45.0]])
    sv = np.array([[1.5, 1.4, 1.3], [0.2, 0.1, 0.05]])
    assert asg.assign_hungarian([0, 1], [1, 2], d, sv, beta=0.02, max_per_robot=1) == {0: [1], 1: [2]}
    assert asg.assign_hungarian([0, 1], [1, 2], d, sv, beta=0.02, max_per_robot=1, busy=False) == \
        {0: [1], 1: [1]}


def test_hungarian_sends_a_second_robot_by_marginal_information() -> None:
    # one target left, two robots: the far one joins only when the marginal information of a second
    # robot, E_z[V(b_z)], exceeds its travel cost
    d = np.array([[1.0], [30.0]])
    for second, expect in ((0.8, [[1], [1]]), (0.4, [[1], []])):
        sv = np.array([[1.0, second]])
        out = asg.assign_hungarian([0, 1], [1], d, sv, beta=0.02, max_per_robot=2)
        assert [out[0], out[1]] == expect


def test_hungarian_idle_robot_takes_a_far_target_unless_told_to_explore() -> None:
    d, sv = np.array([[60.0]]), np.array([[1.0]])
    assert asg.assign_hungarian([0], [3], d, sv, beta=0.02, max_per_robot=1) == {0: [3]}
    assert asg.assign_hungarian([0], [3], d, sv, beta=0.02, max_per_robot=1, busy=False) == {0: []}
    # a second target for the same robot is never compulsory
    d2, sv2 = np.array([[1.0, 60.0]]), np.array([[1.0], [1.0]])
    assert asg.assign_hungarian([0], [3, 4], d2, sv2, beta=0.02, max_per_robot=2) == {0: [3]}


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

"""The milestone sampler against (2), (3), (12)–(15): each mixture component, the weights, the l0
cut-off, and how σ1 and σ2 move with speed (Monte Carlo with fixed seeds, tolerances of several σ)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hysense.agents.sampler import mixture_pdf, mixture_weights, rotate_direction, sample_milestones, sigma1, sigma2

P = dict(v_max=1.0, a=0.6, b=0.5, c=3.0, d=0.5, l0=1.0)


def test_weights_are_reflex_distances_normalised_with_the_l0_cutoff() -> None:
    r = np.array([10.0, 0.5, 1.0, 4.0, 1.01])
    m = mixture_weights(r, l0=1.0)
    expect = np.array([10.0, 0.0, 0.0, 4.0, 1.01]) / 15.01  # (14), l_j = 0 at or below l0
    np.testing.assert_allclose(m, expect)
    assert mixture_weights(np.array([0.3, 1.0]), 1.0).sum() == 0.0


def test_each_component_is_normal_around_its_reflex_with_its_weight() -> None:
    angles = np.array([-1.2, -0.3, 0.4, 1.3])
    ranges = np.array([2.0, 8.0, 4.0, 6.0])
    pose = (3.0, -2.0, 0.7)
    v = 0.4
    n = 40_000
    ms = sample_milestones(pose, v, angles, ranges, n, np.random.default_rng(11), **P)
    s1 = P["a"] * P["v_max"] / (v + P["b"] * P["v_max"])  # (13)
    m = ranges / ranges.sum()  # (14), nothing below l0 here
    for j in range(len(angles)):
        th = ms.theta[ms.component == j]
        frac = len(th) / n
        assert abs(frac - m[j]) < 5 * math.sqrt(m[j] * (1 - m[j]) / n)
        mu = pose[2] + angles[j]  # the reflex direction in the world frame
        assert abs(th.mean() - mu) < 5 * s1 / math.sqrt(len(th))
        assert abs(th.std() / s1 - 1) < 5 / math.sqrt(2 * len(th))
    # the marginal of θ is the mixture (12): compare a histogram with the density
    means = pose[2] + angles
    hist, edges = np.histogram(ms.theta, bins=40, range=(means.min() - 2 * s1, means.max() + 2 * s1))
    mid = 0.5 * (edges[1:] + edges[:-1])
    expect = mixture_pdf(mid, means, m, s1) * n * (edges[1] - edges[0])
    assert np.all(np.abs(hist - expect) < 5 * np.sqrt(expect) + 5)


def test_distance_and_point_follow_2_and_3() -> None:
    pose = (1.0, 2.0, -0.4)
    v = 0.8
    n = 30_000
    ms = sample_milestones(pose, v, np.array([0.0, 0.5]), np.array([9.0, 9.0]), n, np.random.default_rng(3), **P)
    s2 = P["c"] * v / (v + P["d"] * P["v_max"])  # (15)
    assert ms.length.min() >= P["l0"]
    half = ms.length - P["l0"]  # |l^s| with l^s ~ N(0, σ2²): a half-normal
    assert abs(half.mean() - s2 * math.sqrt(2 / math.pi)) < 5 * s2 / math.sqrt(n)
    assert abs(np.sqrt((half ** 2).mean()) / s2 - 1) < 0.02
    d = ms.xy - np.array(pose[:2])
    np.testing.assert_allclose(d, ms.length[:, None] * np.stack([np.cos(ms.theta), np.sin(ms.theta)], 1), atol=1e-12)


def test_l0_cutoff_leaves_no_mass_toward_close_obstacles() -> None:
    angles = np.linspace(-math.pi / 2, math.pi / 2, 16)
    ranges = np.full(16, 10.0)
    ranges[:8] = np.linspace(0.2, 1.0, 8)  # the whole right half is blocked at or below l0
    v = 1.0  # narrow spread: σ1 = 0.4 rad
    ms = sample_milestones((0.0, 0.0, 0.0), v, angles, ranges, 20_000, np.random.default_rng(5), **P)
    assert not np.isin(ms.component, np.arange(8)).any()
    s1 = sigma1(v, 1.0, P["a"], P["b"])
    # no sample toward the blocked reflexes beyond the open components' own 5σ tails
    assert ms.theta.min() > angles[8] - 5 * s1
    assert np.mean(ms.theta < angles[8] - 3 * s1) < 0.002
    # every direction blocked: nothing is sampled, the robot rotates toward the more open side
    blocked = np.full(16, 0.5)
    blocked[12:] = 0.9
    empty = sample_milestones((0.0, 0.0, 0.0), v, angles, blocked, 10, np.random.default_rng(0), **P)
    assert len(empty) == 0
    assert rotate_direction(angles, blocked) == 1.0


@pytest.mark.parametrize("vs", [np.linspace(0.0, 1.0, 11)])
def test_sigma1_shrinks_and_sigma2_grows_with_speed(vs: np.ndarray) -> None:
    s1 = np.array([sigma1(v, 1.0, 0.6, 0.5) for v in vs])
    s2 = np.array([sigma2(v, 1.0, 3.0, 0.5) for v in vs])
    assert np.all(np.diff(s1) < 0) and np.all(np.diff(s2) > 0)
    np.testing.assert_allclose(s1, 0.6 / (vs + 0.5))  # (13) with v_max = 1
    np.testing.assert_allclose(s2, 3.0 * vs / (vs + 0.5))  # (15)
    assert s2[0] == 0.0 and s1[0] == pytest.approx(1.2)
    # and the samples show it: orientation spread narrower, distance spread wider at speed
    one = (np.array([0.0]), np.array([9.0]))
    slow = sample_milestones((0, 0, 0), 0.1, *one, 5000, np.random.default_rng(1), **P)
    fast = sample_milestones((0, 0, 0), 1.0, *one, 5000, np.random.default_rng(1), **P)
    assert fast.theta.std() < 0.6 * slow.theta.std()
    assert fast.length.std() > 2 * slow.length.std()

"""The closed-loop law (20)–(22) and the forward simulation of (4), checked against scipy's solve_ivp."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from hysense.agents.control import (
    Gains,
    Limits,
    Rollout,
    controls_from_error,
    forward_simulate,
    heading_error,
    tracking_controls,
)

G = Gains(a_w=1.5, e=0.9, f=1.0, h=2.0, l=0.5, m=1.0, g=0.6)
IDEAL = Limits(v_max=1.0, w_max=1.5)


def _closed_loop_rhs(goal: np.ndarray, gains: Gains, lim: Limits):  # noqa: ANN202
    """The continuous closed loop, written out again from the paper: (20) γ, (21) w, (22) v, the
    centrifugal limit on the pair, and the unicycle (4)."""

    def rhs(t: float, s: np.ndarray) -> list[float]:
        x, y, th = s
        gamma = (math.atan2(goal[1] - y, goal[0] - x) - th + math.pi) % (2 * math.pi) - math.pi
        rho = math.hypot(goal[0] - x, goal[1] - y)
        w = max(-lim.w_max, min(lim.w_max, gains.a_w * gamma))
        v = min(gains.e / (gains.f + gains.h * abs(gamma) / (gains.l + gains.m * rho)), lim.v_max)
        if abs(v * w) > gains.g:  # at a fixed point of the loop, v_c·w_c is what must obey g
            v = gains.g / abs(w)
        return [v * math.cos(th), v * math.sin(th), w]

    return rhs


def test_forward_simulation_converges_to_the_continuous_closed_loop() -> None:
    goals = np.array([[4.0, 3.0], [-2.0, 1.0], [0.5, -3.5]])
    pose0 = (0.0, 0.0, 0.3)
    horizon = 6.0
    # the ODE reference stops nowhere: compare at times before any sample comes near its goal
    roll = forward_simulate(pose0, (0.0, 0.0), goals, G, IDEAL, horizon, 0.005, reach=0.0)
    for i, g in enumerate(goals):
        ref = solve_ivp(_closed_loop_rhs(g, G, IDEAL), (0, horizon), pose0, rtol=1e-10, atol=1e-10,
                        dense_output=True)
        for t in (1.0, 2.5, 4.0):
            s = int(round(t / 0.005))
            want = ref.sol(t)
            if math.hypot(want[0] - g[0], want[1] - g[1]) < 0.3:
                continue  # near the goal the heading is ill-conditioned
            got = roll.pose[s, i]
            assert math.hypot(got[0] - want[0], got[1] - want[1]) < 0.02, (i, t, got, want)


def test_each_step_integrates_4_exactly_under_the_held_controls() -> None:
    lim = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.2)
    goals = np.array([[3.0, 2.0], [-1.0, 2.5]])
    dt = 0.2
    roll = forward_simulate((1.0, 1.0, -0.5), (0.3, 0.2), goals, G, lim, 5.0, dt, reach=0.3)
    for i in range(len(goals)):
        path = roll.path(i)
        for s in range(len(path) - 1):
            # the speed held over step s is the one recorded after it; ω from the heading change
            v = roll.speed[s + 1, i]
            w = (path[s + 1, 2] - path[s, 2]) / dt
            sol = solve_ivp(lambda t, q, v=v, w=w: [v * math.cos(q[2]), v * math.sin(q[2]), w], (0, dt), path[s],
                            rtol=1e-11, atol=1e-12)
            np.testing.assert_allclose(sol.y[:, -1], path[s + 1], atol=1e-8)


def test_22_never_exceeds_e_over_f_nor_the_centrifugal_limit() -> None:
    rng = np.random.default_rng(0)
    n = 20_000
    x, y = rng.uniform(-5, 5, (2, n))
    th = rng.uniform(-math.pi, math.pi, n)
    v = rng.uniform(0, 1.2, n)
    w = rng.uniform(-2, 2, n)
    gx, gy = rng.uniform(-5, 5, (2, n))
    for gains in (G, Gains(e=1.0, f=0.8, g=1.0), Gains(e=0.5, f=1.0, g=0.3)):
        v_c, w_c = tracking_controls(x, y, th, v, w, gx, gy, gains, IDEAL)
        assert np.all(v_c <= gains.e / gains.f + 1e-12) and np.all(v_c >= 0)
        assert np.all(np.abs(v_c * w_c) <= gains.g + 1e-9)
        assert np.all(np.abs(v_c * w) <= gains.g + 1e-9)  # the paper's pruning with the current w
        assert np.all(np.abs(w_c * v) <= gains.g + 1e-9)  # ... and with the current v
        assert np.all(np.abs(w_c) <= IDEAL.w_max)
    # (22) decreases with |γ| and increases with ρ (far from the centrifugal limit)
    big_g = Gains(g=100.0)
    gam = np.linspace(0, math.pi * 0.99, 50)
    v1, _ = tracking_controls(0.0, 0.0, -gam, 0.0, 0.0, 3.0, 0.0, big_g, IDEAL)
    assert np.all(np.diff(v1) < 0)
    v2, _ = tracking_controls(0.0, 0.0, 0.8, 0.0, 0.0, np.linspace(0.5, 8, 50), 0.0, big_g, IDEAL)
    assert np.all(np.diff(v2) > 0)


def test_20_takes_the_shorter_rotation() -> None:
    gamma, rho = heading_error(np.array([0.0]), np.array([0.0]), np.array([3.0]), np.array([-1.0]), np.array([-0.1]))
    # bearing ≈ −π + 0.1 from a heading of 3.0: turning left by ≈ 0.24 is shorter than turning right
    assert 0 < gamma[0] < 0.3 and rho[0] == math.hypot(1.0, 0.1)
    _, w_c = tracking_controls(0.0, 0.0, 3.0, 0.0, 0.0, -1.0, -0.1, G, IDEAL)
    assert w_c > 0


def test_rollout_reaches_and_stops_at_its_goal() -> None:
    lim = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.2)
    goals = np.array([[3.0, 0.0], [0.0, 3.0], [-2.0, 0.0], [30.0, 0.0]])
    roll = forward_simulate((0.0, 0.0, 0.0), (0.0, 0.0), goals, Gains(), lim, 8.0, 0.2, reach=0.5)
    assert roll.reached.tolist() == [True, True, True, False]
    end = roll.end
    assert np.all(np.hypot(*(end[:3, :2] - goals[:3]).T) <= 0.5)
    assert np.all(roll.speed <= 1.0 + 1e-12)


def _complex_forward_simulate(pose0: tuple[float, float, float], vel0: tuple[float, float], goals: np.ndarray,
                              gains: Gains, lim: Limits, horizon: float, dt: float, reach: float) -> Rollout:
    """An independent formulation of the same rollout: positions and headings as complex numbers
    (z = x + iy, u = e^{iθ}); over one step z += v·dt·u·e^{iwdt/2}·sinc(wdt/2), u *= e^{iwdt} (the
    exact arc of (4), the sinc by its series), frozen samples by multiplying their increments by zero."""
    goals = np.asarray(goals, dtype=float).reshape(-1, 2)
    n = len(goals)
    steps_max = max(1, int(math.ceil(horizon / dt - 1e-9)))
    zs = np.empty((steps_max + 1, n), dtype=complex)
    ths = np.empty((steps_max + 1, n))
    speed = np.empty((steps_max + 1, n))
    g = goals[:, 0] + 1j * goals[:, 1]
    z = np.full(n, complex(pose0[0], pose0[1]))
    th = np.full(n, float(pose0[2]))
    u = np.exp(1j * th)
    v = np.full(n, float(vel0[0]))
    w = np.full(n, float(vel0[1]))
    zs[0], ths[0], speed[0] = z, th, v
    d = g - z
    reached = (d.real ** 2 + d.imag ** 2) <= reach * reach
    steps = np.zeros(n, dtype=int)
    gain_v = 1.0 if lim.tau <= 0 else min(1.0, dt / lim.tau)
    last = 0
    for s in range(1, steps_max + 1):
        if reached.all():
            break
        act = ~reached
        v_c, w_c = controls_from_error(np.angle(d * u.conj()), np.abs(d), v, w, gains, lim)
        v = v + np.minimum(np.maximum((v_c - v) * gain_v, -lim.a_max * dt), lim.a_max * dt) * act
        w = w + np.minimum(np.maximum((w_c - w) * gain_v, -lim.alpha_max * dt), lim.alpha_max * dt) * act
        hw = w * (0.5 * dt * act)
        rot = np.exp(1j * hw)
        h2 = hw * hw
        sinc = 1.0 - h2 * (1.0 / 6.0 - h2 * (1.0 / 120.0 - h2 / 5040.0))
        z = z + ((v * act) * dt) * sinc * u * rot
        u = u * rot * rot
        th = th + 2.0 * hw
        zs[s], ths[s], speed[s] = z, th, v
        steps[act] = s
        d = g - z
        reached = reached | ((d.real ** 2 + d.imag ** 2) <= reach * reach)
        last = s
    pose = np.stack([zs[: last + 1].real, zs[: last + 1].imag, ths[: last + 1]], axis=-1)
    return Rollout(pose, speed[: last + 1], reached, steps)


def test_forward_simulation_equals_an_independent_complex_formulation() -> None:
    """forward_simulate (arc_step per sample) and the complex-number rollout agree to 1e-6 on every
    pose of random batches, and arrive at the same steps."""
    rng = np.random.default_rng(7)
    lims = [Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=3.0, tau=0.2), Limits(),
            Limits(v_max=0.8, w_max=1.2, a_max=2.0, alpha_max=math.inf, tau=0.0)]
    arrived = missed = 0
    for trial in range(90):
        lim = lims[trial % 3]
        pose = (rng.uniform(0, 20), rng.uniform(0, 20), rng.uniform(-3, 3))
        vel = (rng.uniform(-0.2, 1.0), rng.uniform(-1.5, 1.5))
        goals = np.asarray(pose[:2]) + rng.uniform(-6, 6, (int(rng.integers(1, 30)), 2))
        if trial % 5 == 0:
            goals[0] = pose[:2]  # reached before the first step
        reach = 0.0 if trial % 11 == 0 else 0.6
        want = _complex_forward_simulate(pose, vel, goals, G, lim, 8.0, 0.2, reach)
        got = forward_simulate(pose, vel, goals, G, lim, 8.0, 0.2, reach)
        assert got.pose.shape == want.pose.shape, trial
        np.testing.assert_allclose(got.pose, want.pose, rtol=0, atol=1e-6, err_msg=str(trial))
        np.testing.assert_allclose(got.speed, want.speed, rtol=0, atol=1e-9, err_msg=str(trial))
        assert got.reached.tolist() == want.reached.tolist(), trial
        assert got.steps.tolist() == want.steps.tolist(), trial
        arrived += int(want.reached.sum())
        missed += int((~want.reached).sum())
    assert arrived > 100 and missed > 20  # the cases cover samples that arrive and samples that do not

"""Closed-loop control (20)–(22) toward a milestone, and the forward simulation of the unicycle (4)
under that law, vectorised over a batch of milestones (pure numpy).

(20) γ is the signed shortest rotation from the heading θ to the bearing of the milestone;
(21) w_c = a·γ, saturated at ±w_max; (22) v_c = e / (f + h|γ| / (l + m·ρ)), bounded by e/f; then the
centrifugal limit g: v_c ≤ g/|w| and w_c ≤ g/|v| with the current (w, v), as the paper prunes, and in
addition the pair itself is kept within |v_c·w_c| ≤ g by lowering v_c (slowing down rather than
turning less keeps the predicted path inside the checked corridor).

The forward model optionally includes the low-level velocity tracking of the platform (a first-order
lag with time constant τ and acceleration limits, as the world's controller); with ``tau = 0`` and
infinite accelerations the robot follows the commands exactly, which is the paper's "v_c and w_c are
used as the control commands for (4)". Between control steps the pose is integrated exactly (a
circular arc for constant v, w), so the only discretisation is the zero-order hold of the controls.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hysense.runtime.sections import PlannerCfg, RobotsCfg

Values = np.ndarray | float  # an array, or one value: the control law broadcasts over any shapes


@dataclasses.dataclass(frozen=True)
class Gains:
    """The constants of (21)–(22) and the centrifugal limit g (PlannerCfg letters)."""

    a_w: float = 1.5
    e: float = 1.0
    f: float = 1.0
    h: float = 2.0
    l: float = 0.5
    m: float = 1.0
    g: float = 1.0

    @classmethod
    def from_cfg(cls, cfg: PlannerCfg) -> Gains:
        return cls(**{f.name: float(getattr(cfg, f.name)) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class Limits:
    """Platform limits and low-level tracking model (RobotsCfg)."""

    v_max: float = 1.0
    w_max: float = 1.5
    a_max: float = math.inf  # m/s²
    alpha_max: float = math.inf  # rad/s²
    tau: float = 0.0  # s, first-order lag of the velocity tracking (0 = ideal)

    @classmethod
    def from_robots(cls, robots: RobotsCfg) -> Limits:
        return cls(float(robots.v_max), float(robots.w_max), float(robots.a_max), float(robots.alpha_max),
                   float(robots.tau_v))


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Angle(s) in [−π, π)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2 * math.pi) - math.pi


def heading_error(x: Values, y: Values, th: Values, gx: Values, gy: Values) -> tuple[np.ndarray, np.ndarray]:
    """(20): γ, the signed shortest rotation from θ to the bearing of the goal, and ρ, the distance."""
    dx = np.asarray(gx) - x
    dy = np.asarray(gy) - y
    return wrap(np.arctan2(dy, dx) - th), np.hypot(dx, dy)


def controls_from_error(gamma: np.ndarray, rho: np.ndarray, v: Values, w: Values, gains: Gains,
                        lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """(21)–(22) and the centrifugal limit from the heading error γ (20) and the distance ρ."""
    w_c = np.minimum(np.maximum(gains.a_w * gamma, -lim.w_max), lim.w_max)  # (21)
    v_c = gains.e / (gains.f + gains.h * np.abs(gamma) / (gains.l + gains.m * rho))  # (22)
    g = gains.g
    # v_max; then the paper's pruning with the current velocities: v_c ≤ g/|w|, |w_c| ≤ g/|v|
    v_c = np.minimum(np.minimum(v_c, lim.v_max), g / np.maximum(np.abs(w), 1e-12))
    w_lim = g / np.maximum(np.abs(v), 1e-12)
    w_c = np.minimum(np.maximum(w_c, -w_lim), w_lim)
    # and the commanded pair itself within the limit
    v_c = np.minimum(v_c, g / np.maximum(np.abs(w_c), 1e-12))
    return v_c, w_c


def tracking_controls(x: Values, y: Values, th: Values, v: Values, w: Values, gx: Values, gy: Values,
                      gains: Gains, lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """(20)–(22) with the centrifugal limit: commands (v_c, w_c) toward goal (gx, gy) from pose
    (x, y, θ) moving at (v, w). Vectorised over any broadcastable shapes."""
    gamma, rho = heading_error(x, y, th, gx, gy)
    return controls_from_error(gamma, rho, v, w, gains, lim)


def track(v: np.ndarray, v_c: np.ndarray, dt: float, tau: float, acc: float) -> np.ndarray:
    """One step of the low-level tracking model: first-order lag τ, acceleration limit ``acc``."""
    gain = 1.0 if tau <= 0 else min(1.0, dt / tau)
    dv = (v_c - v) * gain
    if math.isfinite(acc):
        dv = np.clip(dv, -acc * dt, acc * dt)
    return v + dv


def arc_step(x: np.ndarray, y: np.ndarray, th: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact integration of (4) over dt for constant (v, w): a circular arc (a line when w = 0)."""
    th1 = th + w * dt
    small = np.abs(w) < 1e-9
    ws = np.where(small, 1.0, w)
    x_arc = x + v / ws * (np.sin(th1) - np.sin(th))
    y_arc = y - v / ws * (np.cos(th1) - np.cos(th))
    mid = th + 0.5 * w * dt
    x_lin = x + v * dt * np.cos(mid)
    y_lin = y + v * dt * np.sin(mid)
    return np.where(small, x_lin, x_arc), np.where(small, y_lin, y_arc), th1


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Predicted paths of a batch: ``pose[s, i]`` is sample i's pose after s control steps."""

    pose: np.ndarray  # (S+1, N, 3)
    speed: np.ndarray  # (S+1, N) linear speed
    reached: np.ndarray  # (N,) bool: came within ``reach`` of its goal within the horizon
    steps: np.ndarray  # (N,) index of the last meaningful pose (reached or horizon)

    @property
    def end(self) -> np.ndarray:
        """(N, 3) pose at ``steps``."""
        n = self.pose.shape[1]
        return self.pose[self.steps, np.arange(n)]

    @property
    def end_speed(self) -> np.ndarray:
        return self.speed[self.steps, np.arange(self.pose.shape[1])]

    def path(self, i: int) -> np.ndarray:
        """(k, 3) poses of sample i up to its end."""
        return self.pose[: self.steps[i] + 1, i]


def forward_simulate(pose0: tuple[float, float, float], vel0: tuple[float, float], goals: np.ndarray,
                     gains: Gains, lim: Limits, horizon: float, dt: float, reach: float) -> Rollout:
    """Forward-simulate the unicycle (4) under the closed-loop law (20)–(22) toward each goal (N, 2).

    Every ``dt`` (zero-order hold): the heading error γ and distance ρ of (20), the commands
    (v_c, w_c) of (21)–(22) with the centrifugal limit, the velocities through the tracking model of
    ``lim`` (:func:`track`), and the pose through (4) integrated exactly for those constant (v, w)
    (:func:`arc_step`). A sample stops (its pose and speed are frozen) once within ``reach`` of its
    goal; ``reached`` tells which did within ``horizon``, ``steps`` the step it arrived at (or the last)."""
    goals = np.asarray(goals, dtype=float).reshape(-1, 2)
    n = len(goals)
    steps_max = max(1, int(math.ceil(horizon / dt - 1e-9)))
    pose = np.empty((steps_max + 1, n, 3))
    speed = np.empty((steps_max + 1, n))
    x = np.full(n, float(pose0[0]))
    y = np.full(n, float(pose0[1]))
    th = np.full(n, float(pose0[2]))
    v = np.full(n, float(vel0[0]))
    w = np.full(n, float(vel0[1]))
    pose[0] = np.stack([x, y, th], axis=-1)
    speed[0] = v
    reached = np.hypot(goals[:, 0] - x, goals[:, 1] - y) <= reach
    steps = np.zeros(n, dtype=int)
    last = 0
    for s in range(1, steps_max + 1):
        if reached.all():
            break
        moving = ~reached
        v_c, w_c = tracking_controls(x, y, th, v, w, goals[:, 0], goals[:, 1], gains, lim)  # (20)–(22)
        v = np.where(moving, track(v, v_c, dt, lim.tau, lim.a_max), v)
        w = np.where(moving, track(w, w_c, dt, lim.tau, lim.alpha_max), w)
        x1, y1, th1 = arc_step(x, y, th, v, w, dt)  # (4)
        x, y, th = np.where(moving, x1, x), np.where(moving, y1, y), np.where(moving, th1, th)
        pose[s] = np.stack([x, y, th], axis=-1)
        speed[s] = v
        steps[moving] = s
        reached = reached | (np.hypot(goals[:, 0] - x, goals[:, 1] - y) <= reach)
        last = s
    return Rollout(pose[: last + 1], speed[: last + 1], reached, steps)


def stopping_distance(v: np.ndarray | float, lim: Limits) -> np.ndarray:
    """Distance to stop from speed v with the tracking model: lag τ plus braking at a_max."""
    v = np.abs(np.asarray(v, dtype=float))
    brake = 0.0 if not math.isfinite(lim.a_max) else v * v / (2 * lim.a_max)
    return v * lim.tau + brake

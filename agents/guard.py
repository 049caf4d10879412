"""The execution guard: the last check of a command against the known map before it is sent.

The tree's paths are checked on the forward model of (4) under (20)–(22) (``agents.control``), but
the robot does not follow that model exactly (the platform's velocity lag is integrated more finely
in the world than in the planner's rollout, and the robot cuts the corner where it switches from one
node to the next). Near an obstacle that difference can exceed the margin, and then nothing but this
guard stands between the robot and a contact.

``guarded_speed`` predicts where the robot goes if it is sent (v_c, w_c) for as long as the world may
apply one command and then told to stop, under the platform's tracking
model (first-order lag τ, accelerations limited to a_max, α_max) integrated in small steps. A
command passes when every predicted position keeps the clearance of the known map (distance to the
nearest known obstacle or the boundary less r + margin) at or above ``min(0, c0)``, c0 being the
clearance where the robot stands: outside the margin it never enters it, inside it never goes
deeper. Failing that, the speed is lowered (v_c/2, v_c/4) and, if none passes, is 0, which brakes
as hard as the platform can. Turning in place never changes a disc's clearance, so w_c is kept.

How long the world may apply one command (``hold``), and how it then stops, is the mode's:

- lockstep: one tick. The world waits for Command k before it steps tick k, so the next command is
  guarded in its turn, and "then stop" is the guard's own assumption: v_c = 0 with w_c kept (it
  brakes along the arc it was turning on).
- realtime: the world drives each robot with the newest command it has until that command is over
  world.command_timeout old, and then its watchdog sends (0, 0). A starved agent's command can thus
  be driven for ``command_hold`` (timeout ticks + 1) ticks and then stopped by the watchdog, and that
  is the path checked (``keep_turn`` false: the watchdog zeroes w too).
"""

from __future__ import annotations

import math

import numpy as np

from hysense.agents.control import Limits
from hysense.agents.known_map import KnownMap

SCALES = (1.0, 0.5, 0.25)  # the speeds tried, as fractions of the command, before 0
STEP = 0.025  # s, integration step of the prediction


def _lagged(v: float, v_c: float, dt: float, tau: float, acc: float) -> float:
    """One step of the platform's velocity tracking: lag τ (exact for a constant command), rate ≤ acc."""
    dv = (v_c - v) * (1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau))
    if math.isfinite(acc):
        dv = max(-acc * dt, min(acc * dt, dv))
    return v + dv


def _steps(v: float, v_c: float, lim: Limits, hold: float, step: float) -> int:
    """How many integration steps :func:`braking_path` takes at most (then the robot has stopped)."""
    t_stop = hold + (abs(v) + abs(v_c)) / (lim.a_max if math.isfinite(lim.a_max) else 1e9) + 6.0 * lim.tau + step
    return max(1, int(math.ceil(t_stop / step)))


def reach(v: float, v_c: float, lim: Limits, hold: float, step: float = STEP) -> float:
    """An upper bound (m) on the length of :func:`braking_path`: while v_c is held |v| stays within
    max(|v|, |v_c|) =: v_m (the lag moves it towards v_c), for at most hold + step; braking from v_m
    at the rate min(v/τ, a_max) covers v_m·τ when v_m ≤ a_max·τ (a pure lag), else
    v_m²/(2 a_max) + a_max·τ²/2, and the path's steps (each at the speed it ends with) cover no more
    than that (a right sum of a falling speed). One more step of v_m is added for rounding."""
    vm = min(max(abs(v), abs(v_c)), lim.v_max)
    a, tau = lim.a_max, max(lim.tau, 0.0)
    if not math.isfinite(a) or vm <= a * tau:
        brake = vm * tau
    else:
        brake = vm * vm / (2.0 * a) + 0.5 * a * tau * tau
    return vm * (hold + 2.0 * step) + brake


def braking_path(pose: tuple[float, float, float], vel: tuple[float, float], v_c: float, w_c: float,
                 lim: Limits, hold: float, step: float = STEP, keep_turn: bool = True) -> np.ndarray:
    """(K, 2) positions passed when (v_c, w_c) is held for ``hold`` s and then v_c = 0 (w_c kept, or
    0 too unless ``keep_turn``) until the robot stops, integrating (4) with the tracking model of
    ``lim`` every ``step`` s. The first row is the start."""
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    v, w = float(vel[0]), float(vel[1])
    n = _steps(v, v_c, lim, hold, step)
    out = [(x, y)]
    for i in range(n):
        cmd = v_c if i * step < hold - 1e-12 else 0.0
        v = _lagged(v, cmd, step, lim.tau, lim.a_max)
        w = _lagged(w, w_c if keep_turn or i * step < hold - 1e-12 else 0.0, step, lim.tau, lim.alpha_max)
        v = max(-lim.v_max, min(lim.v_max, v))
        w = max(-lim.w_max, min(lim.w_max, w))
        x += v * step * math.cos(th + 0.5 * w * step)
        y += v * step * math.sin(th + 0.5 * w * step)
        th += w * step
        out.append((x, y))
        if cmd == 0.0 and abs(v) < 1e-3:
            break
    return np.asarray(out)


def path_clearance(km: KnownMap, pts: np.ndarray, floor: float) -> float:
    """The least clearance of the known map over ``pts`` (exact wherever the grid's lower bound is
    below ``floor``; elsewhere the lower bound, which is already at or above it)."""
    low = km.clearance_lower(pts)
    worst = float(low.min())
    if worst >= floor:
        return worst
    return min(float(km.clearance(p)) if lo < floor else float(lo) for p, lo in zip(pts, low, strict=True))


def command_hold(dt: float, command_timeout: float) -> float:
    """How long (s) a realtime world may drive one command: every tick until the watchdog finds it
    over ``command_timeout`` old (world.sim.watchdog: more than max(1, round(timeout / dt)) ticks)."""
    return (max(1, round(command_timeout / dt)) + 1) * dt


def guarded_speed(pose: tuple[float, float, float], vel: tuple[float, float], v_c: float, w_c: float,
                  km: KnownMap, lim: Limits, hold: float, keep_turn: bool = True) -> float:
    """The speed to send instead of v_c: v_c itself when its braking path (held ``hold`` s, module
    docstring) keeps the clearance at or above min(0, the clearance here), else the largest of v_c/2,
    v_c/4 that does, else 0."""
    if v_c == 0.0:
        return 0.0
    here = float(km.clearance((pose[0], pose[1])))
    # out of reach: the clearance is a distance less a constant, so along the path it falls by at
    # most the path's length; a robot further from the margin than the path can reach (``reach``)
    # passes, as the path itself would, without integrating it
    if here - reach(vel[0], v_c, lim, hold) > 0.0:
        return v_c
    floor = min(0.0, here) - 1e-9
    for s in SCALES:
        if path_clearance(km, braking_path(pose, vel, s * v_c, w_c, lim, hold, keep_turn=keep_turn), floor) >= floor:
            return s * v_c
    return 0.0

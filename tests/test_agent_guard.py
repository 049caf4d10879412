"""The execution guard (agents/guard.py): its braking prediction against the analytic stopping
distance, and, closed loop with the world's own velocity controller, that a robot commanded at full
speed into a known obstacle is stopped short of it from any start, while one far from everything is
left alone."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents.control import Limits, stopping_distance
from hysense.agents.guard import braking_path, command_hold, guarded_speed, reach
from hysense.agents.known_map import KnownMap
from hysense.runtime import geometry as geo
from hysense.world.physics import Limits as WorldLimits
from hysense.world.physics import track_velocity

LIM = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.2)
WLIM = WorldLimits(1.0, 1.5, 1.0, 4.0, 0.2)
BOX = geo.rect(10.0, 10.0, 12.0, 12.0)


def _map() -> KnownMap:
    km = KnownMap((30.0, 30.0), 0.3, margin=0.1)
    km.add_obstacle(0, BOX)
    return km


def test_braking_path_without_lag_stops_at_the_analytic_distance() -> None:
    lim = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.0)
    p = braking_path((0.0, 0.0, 0.0), (0.8, 0.0), 0.8, 0.0, lim, hold=0.1, step=0.001)
    # 0.1 s at 0.8 m/s, then 0.8² / (2·1.0) braking
    assert abs(p[-1, 0] - (0.08 + 0.32)) < 0.005
    assert np.allclose(p[:, 1], 0.0)


def test_braking_path_with_lag_goes_farther_than_without() -> None:
    ideal = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.0)
    a = braking_path((0.0, 0.0, 0.0), (0.8, 0.0), 0.8, 0.0, ideal, hold=0.1)
    b = braking_path((0.0, 0.0, 0.0), (0.8, 0.0), 0.8, 0.0, LIM, hold=0.1)
    assert a[-1, 0] < b[-1, 0] <= 0.08 + float(stopping_distance(0.8, LIM))


def test_far_from_everything_the_command_passes_unchanged() -> None:
    km = _map()
    assert guarded_speed((3.0, 3.0, 0.0), (0.9, 0.0), 1.0, 0.2, km, LIM, 0.1) == 1.0


def test_heading_into_a_box_at_speed_is_slowed_and_away_from_it_is_not() -> None:
    km = _map()
    # 0.6 m from the box's face, less r: 0.3 m of clearance beyond the margin; braking needs more
    pose_in = (9.1, 11.0, 0.0)
    assert guarded_speed(pose_in, (0.9, 0.0), 1.0, 0.0, km, LIM, 0.1) < 1.0
    pose_out = (9.1, 11.0, math.pi)
    assert guarded_speed(pose_out, (0.9, 0.0), 1.0, 0.0, km, LIM, 0.1) == 1.0


def _true_clearance(x: float, y: float) -> float:
    return float(geo.point_polygon_distance(BOX, np.array([[x, y]]))[0]) - 0.3


def _start(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A random start 1.5–4 m off the box, heading roughly at it, moving at a random speed: (x, y, θ, v)."""
    ang = rng.uniform(0, 2 * math.pi)
    dist = rng.uniform(1.5, 4.0)
    x, y = 11.0 + (1.0 + dist) * math.cos(ang), 11.0 + (1.0 + dist) * math.sin(ang)
    th = math.atan2(11.0 - y, 11.0 - x) + rng.uniform(-0.5, 0.5)
    return x, y, th, rng.uniform(0.0, 1.0)


def _aim(px: float, py: float, pth: float) -> float:
    """The reckless controller's turn rate: steer straight at the box's centre."""
    err = (math.atan2(11.0 - py, 11.0 - px) - pth + math.pi) % (2 * math.pi) - math.pi
    return max(-1.5, min(1.5, 1.5 * err))


def _drive(state: tuple[float, float, float, float, float], v_c: float, w_c: float, dt: float, sub: int,
           least: float) -> tuple[float, float, float, float, float, float]:
    """One tick of (v_c, w_c) through the world's velocity controller in ``sub`` substeps: the new
    (x, y, θ, v, w) and the least true clearance met so far."""
    px, py, pth, v, w = state
    h = dt / sub
    for _s in range(sub):
        va, wa = track_velocity(np.float64(v), np.float64(w), np.float64(v_c), np.float64(w_c), h, WLIM)
        v, w = float(va), float(wa)
        px += v * h * math.cos(pth + 0.5 * w * h)
        py += v * h * math.sin(pth + 0.5 * w * h)
        pth += w * h
        least = min(least, _true_clearance(px, py))
    return px, py, pth, v, w, least


def test_closed_loop_full_speed_at_the_box_never_touches_it() -> None:
    """A reckless controller (full speed, steering straight at the box's centre) through the guard,
    integrated with the world's controller at 2 substeps a tick: from 30 random starts around the
    box, moving at random speeds, the disc never touches it. Without the guard every start does."""
    km = _map()
    rng = np.random.default_rng(7)
    dt, sub = 0.1, 2
    touched_unguarded = 0
    for _ in range(30):
        x, y, th, v0 = _start(rng)
        for guarded in (True, False):
            px, py, pth, v, w = x, y, th, v0, 0.0
            least = math.inf
            for _k in range(60):
                w_c = _aim(px, py, pth)
                v_c = 1.0
                if guarded:
                    v_c = guarded_speed((px, py, pth), (v, w), v_c, w_c, km, LIM, dt)
                px, py, pth, v, w, least = _drive((px, py, pth, v, w), v_c, w_c, dt, sub, least)
            if guarded:
                assert least > 0.0, (x, y, th, v0, least)
            else:
                touched_unguarded += least <= 0.0
    assert touched_unguarded == 30


def test_a_starved_agent_in_realtime_is_safe_when_guarded_for_the_watchdogs_hold() -> None:
    """Realtime: the world drives the newest command it has until it is over world.command_timeout
    old, then its watchdog stops the robot (0, 0). An agent that gets CPU only every few ticks (a
    loaded machine) has each command driven that long. Guarded for that hold (``command_hold``), the
    reckless controller never touches the box from 30 starts; guarded for one tick, as in lockstep,
    some starts do."""
    km = _map()
    dt, sub, timeout = 0.1, 2, 0.3
    hold = command_hold(dt, timeout)
    timeout_ticks = round(hold / dt) - 1
    assert timeout_ticks == 3
    touched = {"realtime hold": 0, "one tick": 0}
    rng = np.random.default_rng(11)
    for _ in range(30):
        x, y, th, v0 = _start(rng)
        for case in touched:
            px, py, pth, v, w = x, y, th, v0, 0.0
            least = math.inf
            cmd, k_cmd = (0.0, 0.0), 0
            for k in range(60):
                if k % (timeout_ticks + 2) == 0:  # the agent gets the CPU: a new command, on this pose
                    w_c = _aim(px, py, pth)
                    if case == "realtime hold":
                        v_c = guarded_speed((px, py, pth), (v, w), 1.0, w_c, km, LIM, hold, keep_turn=False)
                    else:
                        v_c = guarded_speed((px, py, pth), (v, w), 1.0, w_c, km, LIM, dt)
                    cmd, k_cmd = (v_c, w_c), k
                v_c, w_c = cmd if k - k_cmd <= timeout_ticks else (0.0, 0.0)  # world.sim.watchdog
                px, py, pth, v, w, least = _drive((px, py, pth, v, w), v_c, w_c, dt, sub, least)
            touched[case] += least <= 0.0
    assert touched["realtime hold"] == 0
    assert touched["one tick"] > 0, touched


def test_reach_bounds_the_braking_paths_length_from_any_state() -> None:
    """``reach`` is what lets the guard pass a command without integrating its path; it must bound
    the path's length for every state, hold and limit (Monte Carlo, 3000 draws), lag and rate limit
    each alone or together, and be close enough to be of use (within 2x of the longest path drawn)."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3000):
        lim = Limits(v_max=rng.uniform(0.2, 2.0), w_max=1.5, a_max=float(rng.choice([rng.uniform(0.2, 3.0), math.inf])),
                     alpha_max=4.0, tau=float(rng.choice([0.0, rng.uniform(0.01, 0.5)])))
        v = rng.uniform(-lim.v_max, lim.v_max)
        v_c = rng.uniform(-lim.v_max, lim.v_max)
        hold = float(rng.choice([0.1, 0.4, rng.uniform(0.0, 1.0)]))
        path = braking_path((0.0, 0.0, rng.uniform(-3, 3)), (v, rng.uniform(-1, 1)), v_c, rng.uniform(-1.5, 1.5),
                            lim, hold, keep_turn=bool(rng.integers(2)))
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        bound = reach(v, v_c, lim, hold)
        assert length <= bound + 1e-9, (lim, v, v_c, hold, length, bound)
        worst = max(worst, length / bound if bound > 0 else 0.0)
    assert worst > 0.5

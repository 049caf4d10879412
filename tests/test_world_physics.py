"""The world's physics (world/physics.py): the low-level controller, the unicycle (4), walls,
collisions by pair type and odometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hysense.runtime.scenario import Scenario, load_scenario
from hysense.runtime.sections import Obstacle, RobotsCfg, Target
from hysense.world.physics import Limits, Physics, track_velocity
from tests.helpers import REPO

LIM = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau_v=0.2)


def scene(starts, obstacles=(), targets=(), size=(20.0, 20.0), **robots) -> Scenario:
    base = load_scenario(REPO / "scenarios" / "paper.toml")
    return dataclasses.replace(
        base, world=dataclasses.replace(base.world, size=size), obstacles=tuple(obstacles),
        targets=tuple(targets), starts=tuple(starts),
        robots=dataclasses.replace(base.robots, count=len(starts), **robots))


def drive(ph: Physics, v, w, seconds: float, dt: float = 0.1, substeps: int = 2) -> list[np.ndarray]:
    ph.set_commands(np.broadcast_to(v, ph.n), np.broadcast_to(w, ph.n))
    out = []
    for _ in range(int(round(seconds / dt))):
        ph.step(dt, substeps)
        out.append(ph.poses().copy())
    return out


# ------------------------------------------------------------------ the controller alone

def test_controller_ramps_at_the_acceleration_limit_then_settles_first_order():
    v, w = np.zeros(1), np.zeros(1)
    h = 0.05
    vs = []
    for _ in range(200):
        v, w = track_velocity(v, w, np.array([1.0]), np.array([-1.5]), h, LIM)
        vs.append((v[0], w[0]))
    vs = np.array(vs)
    # from rest to 1 m/s: the first steps are limited by a_max (first order alone would jump 0.22)
    assert vs[0, 0] == pytest.approx(LIM.a_max * h)
    assert np.all(np.diff(vs[:, 0]) <= LIM.a_max * h + 1e-12)
    assert np.all(np.abs(np.diff(vs[:, 1])) <= LIM.alpha_max * h + 1e-12)
    assert vs[-1, 0] == pytest.approx(1.0, abs=1e-6) and vs[-1, 1] == pytest.approx(-1.5, abs=1e-6)
    # near the target the rate limit no longer binds: exact first-order steps
    v0 = np.array([0.95])
    v1, _ = track_velocity(v0, np.zeros(1), np.array([1.0]), np.zeros(1), h, LIM)
    assert v1[0] == pytest.approx(0.95 + 0.05 * (1 - math.exp(-h / LIM.tau_v)), rel=1e-12)


def test_controller_saturates_commands():
    v, w = np.zeros(2), np.zeros(2)
    for _ in range(400):
        v, w = track_velocity(v, w, np.array([5.0, -5.0]), np.array([9.0, -9.0]), 0.05, LIM)
    assert np.allclose(v, [1.0, -1.0]) and np.allclose(w, [1.5, -1.5])


# ------------------------------------------------------------------ the unicycle (4)

def reference_unicycle(pose0, v_c, w_c, seconds, delay, fine=1e-3):
    """Integrate (4) finely under the continuous first-order, rate-limited velocity tracking of the
    same command (applied after ``delay``); poses every 0.1 s."""
    x, y, th = pose0
    v = w = 0.0
    out = []
    n = int(round(seconds / fine))
    per = int(round(0.1 / fine))
    for i in range(1, n + 1):
        t = i * fine
        if t > delay:
            dv = np.clip((v_c - v) / LIM.tau_v, -LIM.a_max, LIM.a_max)
            dw = np.clip((w_c - w) / LIM.tau_v, -LIM.alpha_max, LIM.alpha_max)
            v += dv * fine
            w += dw * fine
        x += v * math.cos(th) * fine
        y += v * math.sin(th) * fine
        th += w * fine
        if i % per == 0:
            out.append((x, y, th))
    return np.array(out)


@pytest.mark.parametrize("v, w", [(1.0, 0.0), (0.8, 0.5), (0.5, -1.2), (0.0, 1.0)])
def test_free_robot_follows_the_unicycle(v, w):
    pose0 = (10.0, 10.0, 0.3)
    ph = Physics(scene([pose0], size=(60.0, 60.0)))
    got = np.array(drive(ph, v, w, 8.0))[:, 0]
    # the world applies a physics step's end-of-step controller output over the next step: on average
    # half a step (0.025 s) of actuation delay
    ref = reference_unicycle(pose0, v, w, 8.0, delay=0.025)
    err = np.hypot(got[:, 0] - ref[:, 0], got[:, 1] - ref[:, 1])
    dth = np.abs(np.angle(np.exp(1j * (got[:, 2] - ref[:, 2]))))
    assert err.max() < 0.005, err.max()  # 5 mm over an 8 s drive (wrong timing gives 2-3 cm)
    assert dth.max() < 0.005
    # after the transient the body moves at the commanded speed along its heading, without slip
    vel = ph.velocities()[0]
    assert vel[0] == pytest.approx(v, abs=1e-6) and vel[1] == pytest.approx(w, abs=1e-6)
    b = ph.bodies[0]
    lateral = -math.sin(b.angle) * b.velocity.x + math.cos(b.angle) * b.velocity.y
    assert abs(lateral) <= abs(v * math.sin(w * 0.05 / 2)) + 1e-9  # the midpoint heading, no more


def test_odometry_is_the_path_length():
    ph = Physics(scene([(5.0, 10.0, 0.0)], size=(60.0, 60.0)))
    drive(ph, 1.0, 0.4, 10.0)
    ref = reference_unicycle((5.0, 10.0, 0.0), 1.0, 0.4, 10.0, delay=0.025)
    length = np.sum(np.hypot(*np.diff(np.vstack([[5.0, 10.0], ref[:, :2]]), axis=0).T))
    assert ph.distance[0] == pytest.approx(length, rel=0.01)


# ------------------------------------------------------------------ walls and collisions

@pytest.mark.parametrize("heading", [0.0, math.pi, math.pi / 2, 0.3])
def test_robot_driven_into_the_boundary_penetrates_at_most_v_dt_and_counts_once(heading):
    r = 0.3
    start = {0.0: (17.0, 10.0), math.pi: (3.0, 10.0), math.pi / 2: (10.0, 17.0), 0.3: (16.0, 15.0)}[heading]
    ph = Physics(scene([(*start, heading)], size=(20.0, 20.0)))
    worst = 0.0
    for p in drive(ph, 1.0, 0.0, 12.0):
        x, y = p[0, 0], p[0, 1]
        worst = max(worst, r - x, r - y, x - (20 - r), y - (20 - r))
    assert worst <= 1.0 * 0.1  # v·dt
    assert worst > 0.0  # it did reach the wall
    assert ph.collisions["robot-boundary"] == 1  # pushed against the wall for seconds: one contact
    assert ph.robot_collisions[0]["robot-boundary"] == 1
    assert ph.collisions["robot-obstacle"] == 0


def test_robot_into_an_obstacle_and_a_grounded_target_is_stopped_and_counted():
    box = Obstacle(0, ((10.0, 5.0), (12.0, 5.0), (12.0, 15.0), (10.0, 15.0)))
    crate = Target(0, ((10.0, 16.0), (11.0, 16.0), (11.0, 17.0), (10.0, 17.0)), (0.0, 1.0), 0)
    ph = Physics(scene([(5.0, 10.0, 0.0), (5.0, 16.5, 0.0)], obstacles=[box], targets=[crate]))
    for p in drive(ph, 1.0, 0.0, 10.0):
        assert p[0, 0] <= 10.0 - 0.3 + 0.1
        assert p[1, 0] <= 10.0 - 0.3 + 0.1
    assert ph.collisions["robot-obstacle"] == 1 and ph.collisions["robot-target"] == 1
    assert ph.robot_collisions[0]["robot-obstacle"] == 1 and ph.robot_collisions[1]["robot-target"] == 1
    # each contact, once, with where it happened: on the faces the robots drove into
    got = sorted(ph.take_contacts())
    assert [(r, pair, other) for r, pair, other, _ in got] == [(0, "robot-obstacle", None), (1, "robot-target", None)]
    assert got[0][3][0] == pytest.approx(10.0, abs=0.1) and got[1][3][0] == pytest.approx(10.0, abs=0.1)
    assert ph.take_contacts() == []


def test_airborne_targets_do_not_collide():
    kite = Target(0, ((10.0, 9.0), (11.0, 9.0), (11.0, 11.0), (10.0, 11.0)), (2.5, 3.5), 0)
    ph = Physics(scene([(5.0, 10.0, 0.0)], targets=[kite]))
    poses = drive(ph, 1.0, 0.0, 10.0)
    assert poses[-1][0, 0] > 12.0  # drove right under it
    assert sum(ph.collisions.values()) == 0


def test_robot_robot_collision_counted_for_both():
    ph = Physics(scene([(5.0, 10.0, 0.0), (9.0, 10.0, math.pi)]))
    poses = drive(ph, 0.5, 0.0, 6.0)
    gap = min(np.hypot(*(p[0, :2] - p[1, :2])) for p in poses)
    assert gap >= 2 * 0.3 - 0.1
    assert ph.collisions["robot-robot"] == 1
    assert ph.robot_collisions[0]["robot-robot"] == 1 and ph.robot_collisions[1]["robot-robot"] == 1
    (r, pair, other, (x, _y)), = ph.take_contacts()
    assert pair == "robot-robot" and {r, other} == {0, 1} and 6.0 < x < 8.0


def test_limits_come_from_the_scenario():
    cfg = RobotsCfg(v_max=0.4, w_max=0.7, a_max=2.0, alpha_max=3.0, tau_v=0.1)
    assert Limits.from_cfg(cfg) == Limits(0.4, 0.7, 2.0, 3.0, 0.1)
    ph = Physics(scene([(5.0, 10.0, 0.0)], v_max=0.4, w_max=0.7))
    drive(ph, 1.0, 1.0, 5.0)
    assert ph.velocities()[0] == pytest.approx([0.4, 0.7], abs=1e-6)

"""WorldSim (world/sim.py): repeatable observation streams, the truth, zero-order hold."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from hysense.runtime.messages import Observation, Truth
from hysense.runtime.scenario import load_scenario
from hysense.world.sim import WorldSim, watchdog
from tests.helpers import REPO

PAPER = REPO / "scenarios" / "paper.toml"


def run(seed: int, ticks: int = 150, robots=None) -> tuple[list[bytes], WorldSim, list[np.ndarray]]:
    sim = WorldSim(load_scenario(PAPER, seed=seed))
    rng = np.random.default_rng(100 + seed)
    stream, poses = [], [sim.poses().copy()]
    for _ in range(ticks):
        stream += [o.encode() for o in sim.sense(robots)]
        sim.step({i: (float(rng.uniform(0.2, 1.0)), float(rng.uniform(-1, 1))) for i in range(sim.n)})
        poses.append(sim.poses().copy())
    return stream, sim, poses


def test_same_seed_gives_identical_observation_streams():
    a, sa, _ = run(3)
    b, sb, _ = run(3)
    assert a == b
    assert sa.truth().encode() == sb.truth().encode()
    c, sc, _ = run(4)
    assert c != a and sc.truth().trajectory_hash != sa.truth().trajectory_hash
    decoded = [Observation.decode(x) for x in a]
    assert sum(len(o.measurements) for o in decoded) > 0  # the streams carry measurements
    assert sum(len(o.seen_obstacles) for o in decoded) > 0


def test_truth_holds_classes_distances_and_the_trajectory_hash():
    _, sim, poses = run(5, ticks=60)
    tr = Truth.decode(sim.truth(ignored_commands=2).encode())
    sc = sim.scenario
    assert tr.k == 60 and tr.t == pytest.approx(6.0)
    assert tr.classes == {t.id: t.true_class for t in sc.targets}
    assert set(tr.conditions) == {t.id for t in sc.targets}
    assert tr.ignored_commands == 2
    h = hashlib.sha256()
    for p in poses:
        h.update(np.round(p, 9).astype("<f8").tobytes())
    assert tr.trajectory_hash == h.hexdigest()
    for r in tr.robots:
        path = sum(np.hypot(*(poses[i + 1][r.id, :2] - poses[i][r.id, :2])) for i in range(len(poses) - 1))
        # odometry sums physics substeps: at least the per-tick chords, and close to them
        assert path - 1e-9 <= r.distance <= path * 1.01 + 1e-9
        assert set(r.collisions) == set(tr.collisions)
    total = tr.measurements_wide + tr.measurements_accurate
    assert total == sum(sim.model.seq.values())


def test_commands_are_held_until_changed():
    sc = load_scenario(PAPER, seed=1)
    a = WorldSim(sc)
    b = WorldSim(sc)
    a.step({0: (0.5, 0.2)})
    b.step({0: (0.5, 0.2)})
    for _ in range(20):
        a.step()
        b.step({0: (0.5, 0.2)})
    assert np.array_equal(a.poses(), b.poses())
    assert a.poses()[0, 0] != sc.starts[0][0]  # it did move
    assert np.allclose(a.poses()[1:], np.array(sc.starts)[1:])  # the others never had a command


def test_observations_only_for_the_robots_asked_and_consistent_with_the_state():
    sc = load_scenario(PAPER, seed=2)
    sim = WorldSim(dataclasses.replace(sc))
    obs = sim.sense([2, 0])
    assert [o.robot for o in obs] == [0, 2]
    p = sim.poses()
    for o in obs:
        assert o.k == 0 and o.t == 0.0
        assert np.allclose(o.pose, p[o.robot])
        assert len(o.scan_angles) == len(o.scan_ranges) == sc.wide.rays
        assert np.all(o.scan_ranges <= sc.wide.range)
        assert all(m.robot == o.robot and m.k == 0 for m in o.measurements)
        assert {m.target for m in o.measurements} <= {t.id for t in o.seen_targets}
    with pytest.raises(ValueError):
        WorldSim(sc.public())


def test_truth_at_a_past_tick_is_what_it_was_then():
    """The world may step past the coordinator's Done(k): its truth at k does not depend on how far."""
    sc = load_scenario(PAPER, seed=6)
    cmds = [{i: (0.9, 0.4 * (i - 1)) for i in range(3)} for _ in range(30)]
    a, b = WorldSim(sc), WorldSim(sc)
    for k in range(30):
        a.sense()
        a.step(cmds[k])
    for k in range(20):
        b.sense()
        b.step(cmds[k])
    b.sense()  # observation 20: the tick Done names
    assert a.truth(at=20).encode() == b.truth().encode()
    assert a.truth(at=20).k == 20 and a.truth().k == 30
    assert a.truth(at=20).trajectory_hash != a.truth().trajectory_hash
    # a Done far behind (a coordinator restarted late catches up from its earliest report): still at k
    c = WorldSim(sc)
    for k in range(4):
        c.sense()
        c.step(cmds[k])
    c.sense()
    assert a.truth(at=4).encode() == c.truth().encode() and a.truth(at=4).k == 4
    assert a.truth(at=99).k == 30  # a tick never sensed: now


def test_watchdog_stops_robots_whose_newest_command_is_too_old():
    newest = {0: (10, 1.0, 0.5), 1: (5, 0.8, -0.2), 2: (4, 0.3, 0.1)}
    cmds, stopped = watchdog(10, newest, timeout_ticks=5)
    assert cmds == {0: (1.0, 0.5), 1: (0.8, -0.2), 2: (0.0, 0.0)} and stopped == [2]  # 5 ticks old is allowed
    cmds, stopped = watchdog(20, newest, timeout_ticks=5)
    assert set(cmds.values()) == {(0.0, 0.0)} and stopped == [0, 1, 2]
    assert watchdog(3, {}, 5) == ({}, [])


def test_a_stopped_robot_brakes_within_its_acceleration_limit():
    sc = load_scenario(PAPER, overrides=["robots.count=1", "robots.starts=[[1.0, 1.0, 0.0]]"])
    sim = WorldSim(sc)
    for _ in range(40):
        sim.step({0: (1.0, 0.0)})
    v0 = float(sim.physics.velocities()[0][0])
    x0 = sim.poses()[0][0]
    for _ in range(30):
        sim.step({0: (0.0, 0.0)})
    assert v0 > 0.9 and abs(sim.physics.velocities()[0][0]) < 1e-3 and sum(sim.physics.collisions.values()) == 0
    # stopping distance v²/(2 a_max) = 0.5 m at 1 m/s and 1 m/s²; the first-order lag adds a little
    assert 0.3 < sim.poses()[0][0] - x0 < 0.5 + sc.robots.tau_v * v0 + 0.05


def test_measurements_go_out_again_until_a_command_acknowledges_them():
    """An agent killed before logging an observation's measurements (no Command for it) gets them
    again in its robot's next observations; a Command on observation k acknowledges every one up to k.
    The draws do not change: the same world without re-delivery takes the same measurements."""
    sc = load_scenario(PAPER, seed=6)
    cmds = {i: (0.9, 0.3 * (i - 1)) for i in range(3)}
    a, b = WorldSim(sc, redeliver=True), WorldSim(sc)
    taken: dict[int, list] = {0: [], 1: [], 2: []}
    for k in range(60):
        obs_a, obs_b = a.sense(), b.sense()
        for oa, ob in zip(obs_a, obs_b, strict=True):
            taken[ob.robot] += list(ob.measurements)
            ids_a = [m.id for m in oa.measurements]
            assert len(ids_a) == len(set(ids_a))
            if ob.robot == 1:  # robot 1's agent never commands: everything it was sent comes again
                assert ids_a == [m.id for m in taken[1]]
            else:  # the others command every tick: nothing comes twice
                assert ids_a == [m.id for m in ob.measurements]
                a.ack(ob.robot, k)
        a.step(cmds)
        b.step(cmds)
    assert taken[1], "robot 1 measured nothing in 60 ticks: the test shows nothing"
    assert a.unacked(1) == len(taken[1]) and a.unacked(0) == 0
    # robot 1's agent gone at the end: the truth names what went with it, up to the truth's tick
    every = sorted((m.id[0], m.id[1], m.k) for m in taken[1])
    assert a.truth(gone=[1]).gone_holding == every and a.truth(gone=[0]).gone_holding == []
    early = every[0][2]
    assert a.truth(gone=[0, 1], at=early).gone_holding == [x for x in every if x[2] <= early]
    a.ack(1, 59)  # its next incarnation commands: all acknowledged
    assert a.unacked(1) == 0 and a.truth().encode() == b.truth().encode()

"""The world process (world/node.py) on a real Zenoh bus, with in-process stand-ins for the
coordinator and the agents: start-up wait, lockstep barrier, stale incarnations, a robot whose agent
dies, the step timeout, Done, the truth query, realtime ticking."""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterator

import numpy as np
import pytest

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import Command, Control, Done, Observation, Tick, Truth
from tests.helpers import REPO, Children, router, run_id, stop, wait_until

PAPER = str(REPO / "scenarios" / "paper.toml")
WAIT = 15.0  # s: generous bound for anything to arrive (a loaded 2-core machine)
START = 60.0  # s: bound for the world process to import, load the scenario and publish tick 0


class Watcher:
    """Collects ticks and observations in arrival order, with the commands we send interleaved."""

    def __init__(self, bus: Bus, run: str, n: int):
        self.events: list[tuple[str, int, int]] = []  # (what, k, robot)
        self.lock = threading.Lock()
        self.ticks: queue.Queue[Tick] = queue.Queue()
        self.obs: dict[tuple[int, int], Observation] = {}
        bus.subscribe(keys.tick(run), Tick, self._tick)
        for i in range(n):
            bus.subscribe(keys.obs(run, i), Observation, self._obs)

    def _tick(self, key: str, msg: Tick) -> None:
        with self.lock:
            self.events.append(("tick", msg.k, -1))
        self.ticks.put(msg)

    def _obs(self, key: str, msg: Observation) -> None:
        with self.lock:
            self.obs[(msg.k, msg.robot)] = msg

    def sent(self, k: int, robot: int) -> None:
        with self.lock:
            self.events.append(("cmd", k, robot))

    def next_tick(self, timeout: float = WAIT) -> Tick:
        return self.ticks.get(timeout=timeout)

    def wait_obs(self, k: int, robots: list[int]) -> list[Observation]:
        assert wait_until(lambda: all((k, r) in self.obs for r in robots), WAIT), (k, robots)
        with self.lock:
            return [self.obs[(k, r)] for r in robots]


OPEN: list[Bus] = []


@contextlib.contextmanager
def world(*extra: str) -> Iterator[tuple[str, str, Children, object]]:
    """A world process on its own router; every Bus opened meanwhile (``bus``) is closed after."""
    run = run_id("world")
    with router() as ep, Children() as kids:
        p = kids.spawn(["-m", "hysense.world", "--run", run, "--scenario", PAPER, "--connect", ep, "--no-record",
                        "--incarnation", "1", *extra])
        try:
            yield run, ep, kids, p
        finally:
            while OPEN:
                OPEN.pop().close()
            stop(p, timeout=5.0)


def bus(run: str, ep: str, role: str, node_id: str, inc: int, alive: bool = True) -> Bus:
    b = Bus(BusConfig(run, connect=[ep]), role=role, node_id=node_id, incarnation=inc)
    OPEN.append(b)
    if alive:
        b.declare_alive()
    return b


def cmd(b: Bus, run: str, w: Watcher | None, k: int, robot: int, inc: int, v: float = 0.5, om: float = 0.0):
    if w is not None:
        w.sent(k, robot)
    b.put(keys.cmd(run, robot), Command(k=k, robot=robot, incarnation=inc, v=v, w=om))


def test_lockstep_barrier_incarnations_dead_agent_done_and_truth():
    with world("--set", "world.step_timeout=60", "--set", "world.startup_timeout=60") as (run, ep, kids, proc):
        obsbus = bus(run, ep, "rogue", "obs", 1, alive=False)
        watch = Watcher(obsbus, run, 3)
        agents = {i: bus(run, ep, "agent", str(i), 5) for i in range(3)}
        # start-up: the world is ready (its token is up), every agent is here but no coordinator: no tick
        assert obsbus.wait_live(lambda peers: any(p.role == "world" for p in peers), START)
        with pytest.raises(queue.Empty):
            watch.next_tick(timeout=1.5)
        coord = bus(run, ep, "coordinator", "0", 1)
        t0 = watch.next_tick(START)
        assert t0.k == 0 and list(t0.robots_live) == [0, 1, 2] and t0.mode == "lockstep"
        stale = 0
        k = 0
        for k in range(6):
            if k > 0:
                assert watch.next_tick().k == k
            obs = watch.wait_obs(k, [0, 1, 2])
            assert all(o.k == k and len(o.scan_ranges) == 16 for o in obs)
            cmd(agents[0], run, None, k, 0, inc=4)  # a zombie of an older incarnation: ignored
            stale += 1
            for i in range(3):
                cmd(agents[i], run, watch, k, i, inc=5)
        # tick k+1 never came before every command k had been sent
        with watch.lock:
            ev = list(watch.events)
        for kk in range(1, 6):
            t_at = ev.index(("tick", kk, -1))
            assert all(ev.index(("cmd", kk - 1, r)) < t_at for r in range(3))
        # agent 1 dies: the world stops waiting for it and stops its robot
        pose_dead = np.array(watch.wait_obs(5, [1])[0].pose)
        agents[1].close()
        k = 6
        for k in range(6, 40):
            t = watch.next_tick()
            assert t.k == k
            if k > 7:
                assert list(t.robots_live) == [0, 2]
            for i in t.robots_live:
                if i != 1:
                    cmd(agents[i], run, None, k, i, inc=5)
        # it restarts (incarnation 6): its robot stood still meanwhile; incarnation 5 is now stale
        agents[1] = bus(run, ep, "agent", "1", 6)
        while True:
            t = watch.next_tick()
            live = list(t.robots_live)
            for i in live:
                cmd(agents[i], run, None, t.k, i, inc=6 if i == 1 else 5)
            if live == [0, 1, 2]:
                break
        back = watch.wait_obs(t.k, [1])[0]
        v = 0.5
        assert np.hypot(*(np.array(back.pose[:2]) - pose_dead[:2])) < v * v / 2 + 0.2  # braked, then stood
        cmd(agents[0], run, None, t.k + 1, 1, inc=5)  # sent on robot 1's key by the old incarnation
        stale += 1
        k_done = t.k
        coord.put(keys.done(run), Done(k=k_done, t=k_done * 0.1, reason="goal", classified=6))
        # after Done: no more ticks; the truth is served
        def truth() -> Truth | None:
            r = obsbus.query(keys.truth(run), Truth, timeout=3.0)
            return r[0] if r else None

        assert wait_until(lambda: (tr := truth()) is not None and tr.k == k_done and tr.ignored_commands == stale,
                          WAIT)
        tr = truth()
        assert set(tr.classes) == set(range(12)) and len(tr.robots) == 3
        last = tr.k
        with pytest.raises(queue.Empty):
            while True:
                assert watch.next_tick(timeout=1.0).k <= last + 1
        assert truth().k == last
        obsbus.put(keys.control(run), Control(cmd="shutdown", reason="test"))
        assert proc.wait(WAIT) == 0, kids.stderr(proc)


def test_step_timeout_holds_the_last_command_realtime_never_waits_and_the_watchdog_stops_stale_robots():
    with world("--set", "world.step_timeout=0.3") as (run, ep, kids, proc):
        obsbus = bus(run, ep, "rogue", "obs", 1, alive=False)
        watch = Watcher(obsbus, run, 3)
        agents = {i: bus(run, ep, "agent", str(i), 1) for i in range(3)}
        coord = bus(run, ep, "coordinator", "0", 1)
        for k in range(8):  # agent 2 never sends a command: every tick waits 0.3 s, then goes on
            assert watch.next_tick(START if k == 0 else WAIT).k == k
            watch.wait_obs(k, [0, 1, 2])
            for i in (0, 1):
                cmd(agents[i], run, None, k, i, inc=1)
        assert wait_until(lambda: "holding their last" in kids.stderr(proc), WAIT)
        assert coord is not None
    with world("--realtime", "20") as (run, ep, kids, proc):
        obsbus = bus(run, ep, "rogue", "obs", 1, alive=False)
        watch = Watcher(obsbus, run, 3)
        agents = {i: bus(run, ep, "agent", str(i), 1) for i in range(3)}
        coord = bus(run, ep, "coordinator", "0", 1)
        ticks = [watch.next_tick(START if i == 0 else WAIT) for i in range(25)]  # no commands: it ticks on
        assert [t.k for t in ticks] == list(range(25)) and all(t.mode == "realtime" for t in ticks)
        # realtime: the latest command drives while it is fresh (computed within world.command_timeout)
        stale = ticks[-1].k - 10  # 1 s old by the time it arrives: the watchdog refuses to drive on it
        cmd(agents[1], run, None, stale, 1, inc=1, v=1.0)

        def speed(r: int, since: int) -> float:
            with watch.lock:
                return max((abs(o.vel[0]) for (k, i), o in watch.obs.items() if i == r and k > since), default=0.0)

        def drive() -> int:  # a fresh command for robot 0, with the k of the newest tick seen
            k = max(k for k, _ in list(watch.obs))
            cmd(agents[0], run, None, k, 0, inc=1, v=1.0)
            return k

        k_go = drive()
        assert wait_until(lambda: drive() >= 0 and speed(0, k_go) > 0.5, WAIT)
        k_quiet = max(k for k, _ in list(watch.obs))  # robot 0's agent falls silent now
        assert wait_until(lambda: any(o.robot == 0 and abs(o.vel[0]) < 1e-3 for (k, _), o in list(watch.obs.items())
                                      if k > k_quiet + 20), WAIT), "the watchdog did not stop a silent agent's robot"
        assert speed(1, stale) < 1e-3, "a stale command drove robot 1"
        tr = obsbus.query(keys.truth(run), Truth, timeout=3.0)
        assert tr and tr[0].k >= 25 and tr[0].robots[0].distance > 0.0
        assert tr[0].watchdog_stops > 0 and tr[0].robots[1].distance < 1e-6
        assert coord is not None


def test_a_tick_everyone_vanished_from_waits_for_them_instead_of_being_stepped_without():
    """Every agent's and the coordinator's token vanishes while the world waits for Command k (a
    router outage looks so to the world): the tick is not stepped without them. Once they are back,
    it still waits for their Command k (asking for it), and steps on it: no tick is held."""
    with world("--set", "world.step_timeout=60") as (run, ep, kids, proc):
        obsbus = bus(run, ep, "rogue", "obs", 1, alive=False)
        watch = Watcher(obsbus, run, 3)
        agents = {i: bus(run, ep, "agent", str(i), 1) for i in range(3)}
        coord = bus(run, ep, "coordinator", "0", 1)
        for k in range(3):
            assert watch.next_tick(START if k == 0 else WAIT).k == k
            watch.wait_obs(k, [0, 1, 2])
            for i in range(3):
                cmd(agents[i], run, None, k, i, inc=1)
        assert watch.next_tick().k == 3
        watch.wait_obs(3, [0, 1, 2])
        for b in [coord, *agents.values()]:  # all gone at once, Command 3 not sent
            b.close()
        assert wait_until(lambda: "no agent and no coordinator live: pausing" in kids.stderr(proc), WAIT)
        agents = {i: bus(run, ep, "agent", str(i), 1) for i in range(3)}  # back, the same incarnations
        coord = bus(run, ep, "coordinator", "0", 1)
        with pytest.raises(queue.Empty):  # tick 3 waits for Command 3 of robots 0-2
            watch.next_tick(timeout=1.5)
        for i in range(3):
            cmd(agents[i], run, None, 3, i, inc=1)
        assert watch.next_tick().k == 4
        tr = obsbus.query(keys.truth(run), Truth, timeout=3.0)
        assert tr and tr[0].held_ticks == 0 and "holding their last" not in kids.stderr(proc)
        assert coord is not None

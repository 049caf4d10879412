"""The raw half of ``bench.bench_floor``: the lockstep pattern of ``hysense run`` written out over plain
Zenoh, as the floor's baseline. Each of its processes (a world, a coordinator or an agent) is
``python -m hysense.bench.bench_floor --role ROLE …``, which bench_floor starts and hands to ``main`` here.

The same pattern of puts and waits as the real shells (Observations and Tick k; Command k then
Report k from each agent on Observation k and Plan k−1; Plan k once every Report k is in), with
bytes of the same sizes (each starting with k and the sender's id, ``_stamp``) through plain Zenoh
subscribers (``raw_subscribe``), and the joins of runtime/join.py and nothing else: no encoding,
decoding or validation, no liveliness, no repair outboxes. The scenario the floor senses and the
step timeout of its barriers (``SCENARIO``, ``STEP_TIMEOUT``) are shared with the real shells' half,
bench/bench_floor.py, which runs both and measures them.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import Any

from hysense.runtime import keys, sched
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.join import Join
from hysense.runtime.lockstep import Sequencer, Ticks
from hysense.runtime.messages import Command, Measurement, Report, Tick

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "paper.toml"
KEEP: list[Any] = []  # the subscribers declared (a dropped subscriber is undeclared)
_STOP = threading.Event()  # a role's loops end (set before its bus closes)
_LOOPS: list[threading.Thread] = []
STEP_TIMEOUT = 10.0  # s: a barrier that waits longer than this means a process is gone: the run fails


def scenario(robots: int) -> Any:
    from hysense.runtime.scenario import load_scenario

    return load_scenario(SCENARIO, seed=1, overrides=[f"robots.count={robots}"])


# ---------------------------------------------------------------------------------------------- roles

def _stamp(k: int, who: int, like: bytes) -> bytes:
    """(raw) ``like``'s length of bytes that start with k and ``who``: no codec, only the size."""
    head = k.to_bytes(8, "little", signed=True) + who.to_bytes(4, "little")
    return head + like[len(head):]


def _stamp_of(payload: bytes) -> tuple[int, int]:
    return int.from_bytes(payload[:8], "little", signed=True), int.from_bytes(payload[8:12], "little")


def raw_subscribe(bus: Bus, key: str, handler: Any) -> None:
    """(raw) a plain Zenoh subscriber (a callback, as Bus.subscribe declares) handing over (k, who, bytes)."""
    def on_sample(sample: Any) -> None:
        payload = sample.payload.to_bytes()
        handler(*_stamp_of(payload), payload)

    KEEP.append(bus.session.declare_subscriber(key, on_sample))  # (a dropped subscriber is undeclared)


def world(bus: Bus, robots: int, ticks: int) -> None:
    """(raw) Put the set-up's Observations' bytes again every tick, then Tick k; wait for every Command k."""
    from hysense.world.sim import WorldSim

    sim = WorldSim(scenario(robots))
    obs0 = sim.sense(list(range(robots)))
    run = bus.run
    obs_pubs = [bus.publisher(keys.obs(run, r)) for r in range(robots)]
    tick_pub = bus.publisher(keys.tick(run))
    everyone = frozenset(range(robots))
    cmds: Join[int, Any] = Join(lambda: everyone, STEP_TIMEOUT)
    obs_bytes = [o.encode() for o in obs0]
    tick_bytes = Tick(k=0, t=0.0, robots_live=list(range(robots))).encode()
    raw_subscribe(bus, keys.cmd(run, "*"), lambda k, r, payload: cmds.offer(k, r, payload))
    print("ready", flush=True)
    sys.stdin.readline()  # "go": every process is ready
    for k in range(ticks + 1):
        for r in range(robots):
            obs_pubs[r].put(_stamp(k, r, obs_bytes[r]))
        tick_pub.put(_stamp(k, 0, tick_bytes))
        if k == ticks:
            break  # (Tick ``ticks`` marks the end of the last measured tick)
        _, missing = cmds.wait(k, at=everyone)
        if missing:
            raise RuntimeError(f"tick {k}: no command from {sorted(missing)} within {STEP_TIMEOUT} s")


def agent(bus: Bus, robot: int) -> None:
    """(raw) On Observation k and Plan k−1, put Command k and Report k (on whichever thread brings the
    second, as a Sequencer decides; the loop, here the main thread, takes what is left)."""
    run = bus.run
    cmd_pub = bus.publisher(keys.cmd(run, robot))
    report_pub = bus.publisher(keys.report(run, robot))
    coordinator = frozenset({"coordinator"})
    plans: Join[str, Any] = Join(lambda: coordinator, STEP_TIMEOUT, stop=_STOP, keep=8)
    cmd_like = Command(k=0, robot=robot, incarnation=1, v=0.5, w=0.1).encode()
    # for its size: a Report with two wide measurements, as the agents' first ones carry
    seen = [Measurement(id=(robot, i), robot=robot, target=i, sensor="wide", z=0, condition=0, k=0, t=0.0)
            for i in range(2)]
    report_like = Report(k=0, robot=robot, incarnation=1, pose=(12.5, 17.25, -2.5), vel=(0.6, 0.1),
                         mode="explore", distance=0.0, new_obstacles=[], new_targets=[],
                         measurements=seen).encode()

    def act(ko: tuple[int, Any]) -> None:
        k, _ = ko
        plans.release(k - 1)
        cmd_pub.put(_stamp(k, robot, cmd_like))
        report_pub.put(_stamp(k, robot, report_like))

    inbox: Sequencer[tuple[int, Any]] = Sequencer(lambda ko: ko[0], lambda k: k == 0 or plans.complete(k - 1),
                                                  act, lambda: not _STOP.is_set())

    def on_plan(k: int, p: Any) -> None:
        plans.offer(k, "coordinator", p)
        inbox.kick()

    raw_subscribe(bus, keys.obs(run, robot), lambda k, r, payload: inbox.push((k, payload)))
    raw_subscribe(bus, keys.plan(run), lambda k, r, payload: on_plan(k, payload))
    print("ready", flush=True)

    def loop() -> None:  # what no handler acted on (its plan late)
        while not _STOP.is_set():
            taken = inbox.take(0.2)
            if taken is None:
                continue
            (k, o), _ = taken
            try:
                if k > 0:
                    plans.wait(k - 1)
                act((k, o))
            finally:
                inbox.done()

    _start(loop)


def coordinator(bus: Bus, robots: int) -> None:
    """(raw) Once every Report k is in, put Plan k's bytes (the null coordinator's plan)."""
    from hysense.bench.floor_cores import NullCoordinator

    run = bus.run
    plan_pub = bus.publisher(keys.plan(run))
    everyone = frozenset(range(robots))
    reports: Join[int, bool] = Join(lambda: everyone, STEP_TIMEOUT, stop=_STOP)
    ticks = Ticks()
    plan_like = NullCoordinator(scenario(robots)).make_plan(0).encode()

    def loop() -> None:  # follow the Ticks, step by step, each after its Reports
        last = -1
        while not _STOP.is_set():
            newest = ticks.wait_newer(last, 0.1)
            if newest is None:
                continue
            k = reports.step_after(last, newest)
            _, missing = reports.wait(k)
            if _STOP.is_set():
                return
            if missing:
                print(f"tick {k}: no report from {sorted(missing)} within {STEP_TIMEOUT} s", file=sys.stderr)
            plan_pub.put(_stamp(k, 0, plan_like))
            last = k

    raw_subscribe(bus, keys.report(run, "*"), lambda k, r, payload: reports.offer(k, r, True))
    raw_subscribe(bus, keys.tick(run), lambda k, who, payload: ticks.offer(k, everyone))
    _start(loop)
    print("ready", flush=True)


def _start(loop: Any) -> None:
    t = threading.Thread(target=loop, daemon=True)
    _LOOPS.append(t)
    t.start()


def _role_main(a: argparse.Namespace) -> int:
    sched.apply("batch")  # as the launcher has every process of a lockstep run do, before Zenoh starts
    bus = Bus(BusConfig(a.run, connect=[a.connect]), a.role, a.id if a.role == "agent" else 0, 1)
    try:
        if a.role == "world":
            world(bus, a.robots, a.ticks)
        elif a.role == "agent":
            agent(bus, int(a.id))
        else:
            coordinator(bus, a.robots)
        sys.stdin.read()  # until the parent closes our stdin (or dies)
    finally:
        _STOP.set()
        for t in _LOOPS:
            t.join(5.0)
        bus.close()
    return 0



def main(argv: list[str] | None = None) -> int:
    """One raw role (``--role``), until the parent closes its stdin."""
    p = argparse.ArgumentParser(prog="python -m hysense.bench.bench_floor --role")
    p.add_argument("--role", choices=["world", "agent", "coordinator"], required=True)
    p.add_argument("--id", default="0")
    p.add_argument("--run", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--ticks", type=int, required=True)
    p.add_argument("--raw", action="store_true")
    return _role_main(p.parse_args(argv))


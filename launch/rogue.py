"""A rogue publisher for the ``garbage:KEY:RATE`` fault: random bytes and wrong-schema msgpack; and the
insider, an authenticated process that tries to write through reads.

``python -m hysense.launch.rogue --run RUN --connect EP --key robot/*/cmd --rate 200`` puts bad payloads on
every concrete key that KEY names (``*`` expands to robot ids; ``**`` to every subscribed key of the
run) until it is stopped. ``bad_payload`` is also what the fuzzing tests use.

``python -m hysense.launch.rogue --insider --run RUN --connect EP --robots N --zenoh-config agent-0.json5``
plays an insider holding one process's credentials (docs/SECURITY.md): it follows the run's ticks
(what those credentials may read) and, for the next few ticks, sends every queryable of the run a
request carrying a forged message (an Observation, a Plan, a Command: well-formed, so a receiver that
read it would act on it), including the repair requests ``KEY?k=K`` that a sender holds until tick K;
with ``--puts`` it also puts forged messages on the keys of the other processes. It counts what it
sent and what came back, and prints them as one JSON line when it is stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from typing import Any

import msgpack
import numpy as np

from hysense.runtime import keys


def expand(pattern: str, robots: int) -> list[str]:
    """Concrete relative keys named by ``pattern`` (the keys processes subscribe to: keys.PUT_KEYS)."""
    import zenoh

    ke = zenoh.KeyExpr(pattern)
    return [k for k in keys.put_keys(robots) if ke.intersects(zenoh.KeyExpr(k))]


def _rand_value(rng: np.random.Generator, depth: int = 0) -> Any:
    r = rng.integers(0, 9)
    if r == 0:
        return int(rng.integers(-(2**63), 2**63 - 1))
    if r == 1:
        return float(rng.choice([math.nan, math.inf, -math.inf, rng.normal() * 1e300]))
    if r == 2:
        return bytes(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8))
    if r == 3:
        return "x" * int(rng.integers(0, 400))
    if r == 4 and depth < 3:
        return [_rand_value(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))]
    if r == 5 and depth < 3:
        return {str(rng.integers(0, 9)): _rand_value(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))}
    if r == 6:
        return None
    if r == 7:
        return bool(rng.integers(0, 2))
    return float(rng.normal())


def bad_payload(rng: np.random.Generator, good: bytes | None = None) -> bytes:
    """One bad payload: random bytes, truncated or bit-flipped msgpack, wrong types, NaN and inf,
    oversized arrays, unknown fields, wrong schema version."""
    kind = int(rng.integers(0, 8))
    if kind == 0:
        return bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8))
    if kind == 1 and good:
        return good[: int(rng.integers(0, max(1, len(good))))]
    if kind == 2 and good:
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == 3 and good:
        d = msgpack.unpackb(good, raw=False, strict_map_key=False)
        if isinstance(d, dict) and d:
            field = list(d)[int(rng.integers(0, len(d)))]
            d[field] = _rand_value(rng)
            return msgpack.packb(d, use_bin_type=True)
    if kind == 4 and good:
        d = msgpack.unpackb(good, raw=False, strict_map_key=False)
        if isinstance(d, dict):
            d[f"extra{int(rng.integers(0, 9))}"] = 1
            return msgpack.packb(d, use_bin_type=True)
    if kind == 5:
        return msgpack.packb({"_v": 1, "k": 1, "arr": list(range(int(rng.integers(5000, 20000))))})
    if kind == 6 and good:
        d = msgpack.unpackb(good, raw=False, strict_map_key=False)
        if isinstance(d, dict):
            d["_v"] = int(rng.integers(2, 99))
            return msgpack.packb(d, use_bin_type=True)
    return msgpack.packb(_rand_value(rng), use_bin_type=True)


QUERYABLES = ("robot/{i}/cmd", "robot/{i}/report", "robot/{i}/obs", "robot/{i}/log", "world/truth",
              "coord/plan", "coord/map", "coord/coverage", "coord/done", "coord/state")


def forged(k: int, robot: int) -> dict[str, bytes]:
    """Well-formed messages no genuine sender made: a robot's pose far away, a plan sending everyone to
    target 0, a command at full speed."""
    from hysense.runtime.messages import Command, Observation, Plan

    obs = Observation(k=k, t=0.1 * k, robot=robot, pose=(1.0, 1.0, 0.0), vel=(0.0, 0.0),
                      scan_angles=np.zeros(4, dtype=np.float32), scan_ranges=np.ones(4, dtype=np.float32),
                      seen_obstacles=[], seen_targets=[], measurements=[], neighbors=[])
    plan = Plan(k=k, version=10**6, incarnation=10**6, assignments={robot: [0]}, targets=[], obstacles_version=0,
                robot_modes={robot: "exploit"}, classified=0, goal=1)
    cmd = Command(k=k, robot=robot, incarnation=10**6, v=5.0, w=3.0)
    return {"obs": obs.encode(), "plan": plan.encode(), "cmd": cmd.encode()}


def insider(a: argparse.Namespace, stop: threading.Event) -> dict[str, int]:
    """The insider's loop (see the module docstring); returns its counts."""
    import zenoh

    from hysense.runtime.bus import Bus, BusConfig

    role, _, nid = (a.identity or "agent-0").rpartition("-")
    bus = Bus(BusConfig(a.run, connect=a.connect, zenoh_config=a.zenoh_config), role=role, node_id=nid,
              incarnation=1)
    p = keys.prefix(a.run)
    newest = [0]
    lock = threading.Lock()
    counts = {"queries": 0, "replies": 0, "puts": 0, "ticks_seen": 0}

    def on_tick(sample: zenoh.Sample) -> None:  # any message carrying k will do; agent 0 reads its obs
        try:
            k = int(msgpack.unpackb(sample.payload.to_bytes(), raw=False, strict_map_key=False).get("k", 0))
        except (ValueError, TypeError, AttributeError, msgpack.UnpackException):
            return
        with lock:
            counts["ticks_seen"] += 1
            newest[0] = max(newest[0], k)

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            with lock:
                counts["replies"] += 1

    subs = [bus.session.declare_subscriber(f"{p}/{k}", on_tick) for k in ("robot/0/obs", "coord/plan", "world/tick")]
    period = 1.0 / a.rate if a.rate > 0 else 0.5
    while not stop.is_set():
        with lock:
            k0 = newest[0]
        for k in range(k0 + 1, k0 + 3):  # ticks not produced yet: a repair request is held until then
            for i in range(a.robots):
                msgs = forged(k, i)
                for rel in QUERYABLES:
                    if rel in a.skip or (i > 0 and "{i}" not in rel):
                        continue  # (the coordinator's and the world's keys once a round)
                    key = f"{p}/{rel.replace('{i}', str(i))}"
                    for name in ("obs", "plan", "cmd"):
                        sel = f"{key}?k={k}" if "log" not in rel else key
                        try:
                            bus.session.get(sel, handler=on_reply, payload=msgs[name], timeout=1.0)
                        except Exception:  # noqa: BLE001 (a closed session at shutdown)
                            return counts
                        with lock:
                            counts["queries"] += 1
                if a.puts and i != 0:
                    for rel, name in (("robot/{i}/cmd", "cmd"), ("robot/{i}/obs", "obs"), ("coord/plan", "plan")):
                        bus.session.put(f"{p}/{rel.replace('{i}', str(i))}", msgs[name])
                        with lock:
                            counts["puts"] += 1
        stop.wait(period)
    for s in subs:
        s.undeclare()
    bus.close()
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hysense.launch.rogue")
    ap.add_argument("--run", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--key", help="garbage: the key pattern to flood")
    ap.add_argument("--rate", type=float, default=20.0, help="garbage: puts per second; insider: rounds per second")
    ap.add_argument("--insider", action="store_true", help="try to write through every queryable (see above)")
    ap.add_argument("--puts", action="store_true", help="insider: also put forged messages on others' keys")
    ap.add_argument("--identity", default="agent-0", help="insider: the ROLE-ID its credentials are of")
    ap.add_argument("--skip", action="append", default=[], metavar="KEY",
                    help="insider: leave out this queryable (as QUERYABLES spells it; repeat)")
    ap.add_argument("--robots", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zenoh-config")
    ap.add_argument("--count", type=int, default=0, help="stop after this many (0: until stopped)")
    a = ap.parse_args(argv)
    from hysense.runtime.bus import Bus, BusConfig

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if a.insider:
        counts = insider(a, stop)
        print(json.dumps(counts), flush=True)
        return 0
    if a.key is None:
        print("rogue: --key is required (or --insider)", file=sys.stderr)
        return 2
    bus = Bus(BusConfig(a.run, connect=a.connect, zenoh_config=a.zenoh_config), role="rogue", node_id="0",
              incarnation=1)
    targets = [f"{keys.prefix(a.run)}/{k}" for k in expand(a.key, a.robots)]
    if not targets:
        print(f"rogue: {a.key!r} names no key of the run", file=sys.stderr)
        return 2
    rng = np.random.default_rng(np.random.SeedSequence([a.seed, 99]))
    period = 1.0 / a.rate if a.rate > 0 else 1.0
    sent = 0
    nxt = time.monotonic()
    while not stop.is_set() and (a.count == 0 or sent < a.count):
        key = targets[sent % len(targets)]
        bus.put(key, bad_payload(rng, None), block=False)
        sent += 1
        nxt += period
        stop.wait(max(0.0, nxt - time.monotonic()))
    bus.close()
    print(f"rogue: sent {sent} bad payloads", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A rogue publisher for the ``garbage:KEY:RATE`` fault: random bytes and wrong-schema msgpack.

``python -m launch.rogue --run RUN --connect EP --key robot/*/cmd --rate 200`` puts bad payloads on
every concrete key that KEY names (``*`` expands to robot ids; ``**`` to every subscribed key of the
run) until it is stopped. ``bad_payload`` is also what the fuzzing tests use.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

import msgpack
import numpy as np

from runtime import keys


def expand(pattern: str, robots: int) -> list[str]:
    """Concrete relative keys named by ``pattern`` (the keys processes subscribe to: keys.PUT_KEYS)."""
    import zenoh

    ke = zenoh.KeyExpr(pattern)
    return [k for k in keys.put_keys(robots) if ke.intersects(zenoh.KeyExpr(k))]


def _rand_value(rng: np.random.Generator, depth: int = 0):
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m launch.rogue")
    ap.add_argument("--run", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--key", required=True)
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--robots", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zenoh-config")
    ap.add_argument("--count", type=int, default=0, help="stop after this many (0: until stopped)")
    a = ap.parse_args(argv)
    from runtime.bus import Bus, BusConfig

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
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

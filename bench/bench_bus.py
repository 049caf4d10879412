"""``python -m hysense.bench.bench_bus [--json] [-n N]``: bus round trip against raw Zenoh, side by side.

Two processes (this one and an echo child), a Zenoh router as a third process on a free loopback port,
all started here. A round trip is: encode a Command, put it on ``ping`` through a declared publisher
of our bus, the echo child's bus decodes and validates it and its handler puts it back on ``pong``
(encoded again), and our handler decodes it. The raw round trip is the same path over the same Zenoh
sessions with bytes only (no codec, no validation). Ours and raw are interleaved in rounds so that load
from other processes on the machine hits both alike.

Topologies: ``client`` (both processes clients of the router, which relays) and ``peer`` (both peers,
listening on their own loopback ports, gossip on: they mesh directly and the router only introduces).
The headline figures (``ours_p50_us`` …, ``ratio_p50``) are for ``client``, the default; both are in
``topologies``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.runtime import keys  # noqa: E402
from hysense.runtime.bus import Bus, BusConfig  # noqa: E402
from hysense.runtime.messages import Command  # noqa: E402

ROUNDS = 10
WARMUP = 100


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _keys(run: str) -> dict[str, str]:
    p = keys.prefix(run)
    return {"ping": f"{p}/bench/ping", "pong": f"{p}/bench/pong",
            "raw_ping": f"{p}/bench/raw_ping", "raw_pong": f"{p}/bench/raw_pong"}


def echo(run: str, connect: str, mode: str) -> int:
    """The echo child: ours (decode, validate, re-encode) and raw (bytes) on one session."""
    import zenoh

    k = _keys(run)
    bus = Bus(BusConfig(run, connect=[connect], mode=mode), "rogue", "echo", 0)
    pong = bus.publisher(k["pong"])
    bus.subscribe(k["ping"], Command, lambda key, msg: pong.put(msg))
    raw_pong = bus.session.declare_publisher(k["raw_pong"], congestion_control=zenoh.CongestionControl.BLOCK)
    raw_sub = bus.session.declare_subscriber(k["raw_ping"], lambda s: raw_pong.put(s.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin (or dies)
    raw_sub.undeclare()
    bus.close()
    return 0


def _matched(pub: Any) -> bool:
    """Whether the zenoh Publisher ``pub`` has a matching subscriber (zenoh's stub types ``matching_status``
    as a bool; it is a MatchingStatus, whose ``matching`` is that bool)."""
    return bool(pub.matching_status.matching)


def _pcts(x: list[float]) -> dict[str, float]:
    a = np.asarray(x) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "mean_us": float(a.mean())}


def _measure(topology: str, router_ep: str, n: int) -> dict[str, Any]:
    import zenoh

    run = f"bench-{os.getpid()}-{topology}"
    k = _keys(run)
    bus = Bus(BusConfig(run, connect=[router_ep], mode=topology), "rogue", "ping", 0)
    got: queue.SimpleQueue[Any] = queue.SimpleQueue()
    bus.subscribe(k["pong"], Command, lambda key, msg: got.put(msg))
    raw_sub = bus.session.declare_subscriber(k["raw_pong"], lambda s: got.put(s.payload.to_bytes()))
    ping = bus.publisher(k["ping"])
    raw_ping = bus.session.declare_publisher(k["raw_ping"], congestion_control=zenoh.CongestionControl.BLOCK)
    child = subprocess.Popen([sys.executable, "-m", "hysense.bench.bench_bus", "--echo", "--run", run,
                              "--connect", router_ep, "--mode", topology], cwd=REPO,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != b"ready":
            raise RuntimeError("echo child did not start")
        msg = Command(k=123456, robot=7, incarnation=1_734_000_000_000_000, v=0.734, w=-0.25)
        raw_payload = msg.encode()  # the same bytes as ours sends
        deadline = time.monotonic() + 20
        while not (_matched(ping._pub) and _matched(raw_ping)):
            if time.monotonic() > deadline:
                raise RuntimeError("echo child's subscribers never matched")
            time.sleep(0.01)

        def ours_once() -> float:
            t0 = time.perf_counter()
            ping.put(msg)
            reply = got.get(timeout=5.0)
            dt = time.perf_counter() - t0
            assert isinstance(reply, Command) and reply == msg
            return dt

        def raw_once() -> float:
            t0 = time.perf_counter()
            raw_ping.put(raw_payload)
            reply = got.get(timeout=5.0)
            dt = time.perf_counter() - t0
            assert reply == raw_payload
            return dt

        for _ in range(WARMUP):
            ours_once()
            raw_once()
        ours: list[float] = []
        raw: list[float] = []
        per_round = max(1, n // ROUNDS)
        for r in range(ROUNDS):
            first, second = (ours_once, raw_once) if r % 2 == 0 else (raw_once, ours_once)
            for _ in range(per_round):
                (ours if first is ours_once else raw).append(first())
            for _ in range(per_round):
                (ours if second is ours_once else raw).append(second())
        links = {"peers": len(list(bus.session.info.peers_zid())),
                 "routers": len(list(bus.session.info.routers_zid()))}
    finally:
        if child.stdin is not None:
            child.stdin.close()
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(5)
        raw_sub.undeclare()
        bus.close()
    o, w = _pcts(ours), _pcts(raw)
    return {"ours_p50_us": o["p50_us"], "ours_p99_us": o["p99_us"], "ours_mean_us": o["mean_us"],
            "raw_p50_us": w["p50_us"], "raw_p99_us": w["p99_us"], "raw_mean_us": w["mean_us"],
            "ratio_p50": o["p50_us"] / w["p50_us"], "n": len(ours), "sessions_seen": links}


def _codec_cost(n: int = 20_000) -> dict[str, float]:
    """Encode + decode/validate of the Command alone, in µs (what ours adds per hop, twice per trip)."""
    msg = Command(k=123456, robot=7, incarnation=1_734_000_000_000_000, v=0.734, w=-0.25)
    payload = msg.encode()
    t0 = time.perf_counter()
    for _ in range(n):
        msg.encode()
    t1 = time.perf_counter()
    for _ in range(n):
        Command.decode(payload, "k")
    t2 = time.perf_counter()
    return {"encode_us": (t1 - t0) / n * 1e6, "decode_us": (t2 - t1) / n * 1e6, "payload_bytes": len(payload)}


def run(json_out: bool, n: int = 2000) -> dict[str, Any]:
    """Measure both topologies; print a table (or JSON with ``json_out``); return the figures."""
    router_ep = _free_endpoint()
    router = subprocess.Popen([sys.executable, "-m", "hysense.runtime.router", "--listen", router_ep], cwd=REPO,
                              stdout=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert router.stdout is not None
        if not router.stdout.readline().startswith(b"ready"):
            raise RuntimeError("router did not start")
        topologies = {t: _measure(t, router_ep, n) for t in ("client", "peer")}
    finally:
        router.terminate()
        try:
            router.wait(10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(5)
    head = topologies["client"]
    out: dict[str, Any] = {
        "ours_p50_us": head["ours_p50_us"], "ours_p99_us": head["ours_p99_us"],
        "raw_p50_us": head["raw_p50_us"], "raw_p99_us": head["raw_p99_us"], "ratio_p50": head["ratio_p50"],
        "topology": "client (both processes clients of a router process; the router relays)",
        "topologies": topologies,
        "peer_vs_client_ours_p50": topologies["peer"]["ours_p50_us"] / head["ours_p50_us"],
        "codec": _codec_cost(),
        "n": n, "target_ratio_p50": 1.2,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load1": os.getloadavg()[0]},
    }
    if json_out:
        print(json.dumps(out, indent=1))
    else:
        print(f"bus round trip, Command of {out['codec']['payload_bytes']} B, n = {n} per side, "
              f"load {out['machine']['load1']:.1f} on {out['machine']['cpus']} cpus")
        print(f"{'topology':<8} {'ours p50':>9} {'ours p99':>9} {'raw p50':>9} {'raw p99':>9} {'ratio':>6}")
        for t, r in topologies.items():
            print(f"{t:<8} {r['ours_p50_us']:>8.0f}µ {r['ours_p99_us']:>8.0f}µ {r['raw_p50_us']:>8.0f}µ "
                  f"{r['raw_p99_us']:>8.0f}µ {r['ratio_p50']:>6.3f}")
        c = out["codec"]
        print(f"codec: encode {c['encode_us']:.1f} µs, decode+validate {c['decode_us']:.1f} µs")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hysense.bench.bench_bus", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("-n", type=int, default=2000, help="round trips per side and topology")
    p.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--run", help=argparse.SUPPRESS)
    p.add_argument("--connect", help=argparse.SUPPRESS)
    p.add_argument("--mode", default="client", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.echo:
        return echo(a.run, a.connect, a.mode)
    run(a.json, a.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())

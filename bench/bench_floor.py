"""``python -m hysense.bench.bench_floor [--json] [--robots 3,16] [--ticks N]``: lockstep with the work taken out.

What a lockstep tick costs before any sensing, physics, planning or fusion: the processes of
``hysense run`` (a router process; a world, a coordinator and N agents, each its own process and bus
client of the router) are the real shells (``WorldNode``, ``CoordinatorNode``, ``AgentNode``: their
subscriptions, joins, gap repair, liveliness, puts and queryables, codecs and congestion control),
each with its pure core swapped for a null one (bench/floor_cores.py): the world senses once, at
set-up (the paper scenario with N robots: real scans, neighbours, sightings and measurements), and
hands those Observations out again every tick with its k and t, and never moves; an agent always
decides the same command; the coordinator fuses nothing and makes the same plan every tick (every
target with its polygon and a uniform belief, one assignment per robot). This process subscribes to
the Ticks, as the launcher does for its progress line.

Each robot count is run twice, alternating which goes first: ``ours`` as above, and ``raw``, the same
pattern of puts and waits (Observations and Tick k; Command k then Report k from each agent on
Observation k and Plan k−1; Plan k once every Report k is in) with bytes of the same sizes (each
starting with k and the sender's id) through plain Zenoh subscribers, written out in
bench/floor_raw.py with the joins of runtime/join.py and nothing else: no encoding, decoding or
validation, no liveliness, no repair outboxes. This module starts both and measures them. The
difference is our codec's, bus layer's and shells' share of the floor; the rest is Zenoh's, Python's
and the scheduler's.

Every process runs under SCHED_BATCH, as in a lockstep run (runtime/sched.py).

The real-time factor is sim time over wall time between the Tick of the first measured tick and
that of the last (after ``--warmup`` ticks), seen by this process. The CPU per tick of every role
comes from /proc (utime + stime of every process, read when those two Ticks arrive). So it is a
floor: a run of the paper scenario does all of this plus its work, and cannot be faster than the
floor with the same robot count on the same machine (its messages are also larger: reports carry
detections, plans change).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.bench import floor_raw  # noqa: E402
from hysense.bench.floor_raw import KEEP, SCENARIO, STEP_TIMEOUT, raw_subscribe, scenario  # noqa: E402
from hysense.runtime import keys  # noqa: E402
from hysense.runtime.bus import Bus, BusConfig  # noqa: E402
from hysense.runtime.messages import Tick  # noqa: E402

CORES = REPO / "bench" / "floor_cores.py"  # (run by its path: with --shells, the shells' tree comes first)


def _thread_ticks(pid: int) -> dict[str, int]:
    """utime + stime of each thread of ``pid`` in clock ticks, summed by thread name (/proc/PID/task)."""
    out: dict[str, int] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as fh:
                name = fh.read().strip().rstrip("0123456789-")
            with open(f"/proc/{pid}/task/{tid}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended
            continue
        out[name] = out.get(name, 0) + int(f[11]) + int(f[12])
    return out


def _cpu_ticks(pid: int) -> int:
    """utime + stime of ``pid`` in clock ticks (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return int(f[11]) + int(f[12])


# --------------------------------------------------------------------------------------------- runner

def measure(robots: int, ticks: int, warmup: int, dt: float, raw: bool = False, bridge: bool = False,
            consumer: bool = True, rate: float | None = None, shells: Path | None = None) -> dict[str, Any]:
    """One floor run with ``robots`` agents: RTF and CPU per tick per role over ``ticks`` ticks.
    ``raw``: the same run with bytes of the same sizes and plain Zenoh subscribers (no codec).
    ``bridge``: also the ROS 2 bridge (bridge/node.py), and this process subscribed to all its topics
    (a ROS consumer, as rviz2 would be; the samples it got are under ``ros_samples``) unless not
    ``consumer``; ``rate``: the bridge's ``--rate`` (None: its default); ``shells``: the world's,
    coordinator's and agents' shells from another checkout (a baseline)."""
    tag = "raw" if raw else "bridge" if bridge else "ours"
    run = f"floor-{os.getpid()}-{robots}-{tag}-{int(time.time() * 1e3) % 100000}"
    from hysense.launch.run import free_port  # (the runner's only: the roles need none of the launcher)

    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs: list[tuple[str, subprocess.Popen]] = []
    bus = None
    logs = Path(tempfile.mkdtemp(prefix="floor-"))  # the shells' stderr, shown if the run fails
    try:
        router = subprocess.Popen([sys.executable, "-m", "hysense.runtime.router", "--listen", ep, "--sched", "batch",
                                   "--log-level", "WARNING"], cwd=REPO, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        procs.append(("router", router))
        assert router.stdout is not None
        if not router.stdout.readline().startswith(b"ready"):
            raise RuntimeError("the router did not start")
        seen: queue.SimpleQueue[tuple[int, float]] = queue.SimpleQueue()
        bus = Bus(BusConfig(run, connect=[ep]), "rogue", "floor", 0)
        ros_samples = [0]
        if bridge:
            procs.append(("bridge", _start_bridge(run, ep, robots, env, rate)))

            def count(sample: Any) -> None:
                ros_samples[0] += 1

            if consumer:
                KEEP.append(bus.session.declare_subscriber("0/**", count))
            _wait_ros_node(bus)
        if raw:
            raw_subscribe(bus, keys.tick(run), lambda k, who, payload: seen.put((k, time.perf_counter())))
            _start_raw(procs, run, ep, robots, warmup + ticks, env)
        else:
            bus.subscribe(keys.tick(run), Tick, lambda key, m: seen.put((m.k, time.perf_counter())))
            # the real shells: the world starts ticking once the coordinator's and every agent's
            # liveliness tokens are up (each declares its token after its subscriptions)
            _start_shells(procs, run, ep, robots, (warmup + ticks + 100) * dt, env, logs, shells)
        world_p = procs[-1][1]
        marks: dict[int, tuple[float, dict[int, int]]] = {}
        threads: dict[int, dict[str, int]] = {}  # the bridge's threads' CPU at the two marks
        deadline = time.monotonic() + 60 + 0.2 * (warmup + ticks) * robots
        while len(marks) < 2:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError("the floor run did not finish in time" + _tails(logs))
            try:
                k, at = seen.get(timeout=min(left, 1.0))
            except queue.Empty:
                if world_p.poll() is not None:
                    raise RuntimeError(f"the world exited ({world_p.returncode})" + _tails(logs)) from None
                continue
            if k in (warmup, warmup + ticks):
                marks[k] = (at, {p.pid: _cpu_ticks(p.pid) for _, p in procs})
                if bridge:
                    threads[k] = _thread_ticks(dict((r, p) for r, p in procs)["bridge"].pid)
        (t0, c0), (t1, c1) = marks[warmup], marks[warmup + ticks]
        hz = os.sysconf("SC_CLK_TCK")
        cpu: dict[str, list[float]] = {}
        for role, p in procs:
            cpu.setdefault(role, []).append(round((c1[p.pid] - c0[p.pid]) / hz / ticks * 1e3, 3))
        wall = t1 - t0
        return {"rtf": round(ticks * dt / wall, 2), "tick_ms": round(wall / ticks * 1e3, 3), "ticks": ticks,
                "pids": [p.pid for _, p in procs],
                "cpu_ms_per_tick": {r: round(sum(v), 3) for r, v in cpu.items()},
                "cpu_ms_per_tick_each": cpu,
                "cpu_ms_per_tick_total": round(sum(sum(v) for v in cpu.values()), 3),
                **({"ros_samples": ros_samples[0],
                    "bridge_threads_ms_per_tick": {n: round((v - threads[warmup].get(n, 0)) / hz / ticks * 1e3, 3)
                                                   for n, v in threads[warmup + ticks].items()
                                                   if v > threads[warmup].get(n, 0)}} if bridge else {})}
    finally:
        KEEP.clear()
        if bus is not None:
            bus.close()
        for _, p in procs:
            if p.stdin is not None:
                try:
                    p.stdin.close()
                except OSError:
                    pass
        for role, p in procs:
            if p.poll() is None and (p is procs[0][1] or role == "bridge" or not raw):
                p.terminate()
        for _, p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        shutil.rmtree(logs, ignore_errors=True)

def _start_raw(procs: list[tuple[str, subprocess.Popen]], run: str, ep: str, robots: int, ticks: int,
               env: dict[str, str]) -> None:
    """(raw) The roles of this module, then "go" to the world once all of them are ready."""
    base = [sys.executable, "-m", "hysense.bench.bench_floor", "--run", run, "--connect", ep, "--robots", str(robots),
            "--ticks", str(ticks)]
    roles = [("coordinator", ["--role", "coordinator"])] + \
        [("agent", ["--role", "agent", "--id", str(r)]) for r in range(robots)] + [("world", ["--role", "world"])]
    started = []
    for role, extra in roles:
        p = subprocess.Popen(base + extra, cwd=REPO, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        procs.append((role, p))
        started.append((role, p))
    for role, p in started:
        assert p.stdout is not None
        if p.stdout.readline().strip() != b"ready":
            raise RuntimeError(f"the {role} did not start (exit {p.poll()})")
    time.sleep(2.0)  # every subscription matched (the world waited for "go" with its publishers declared;
    # a Plan 0 put before the agents' plan subscription has matched is lost, and tick 1 stalls)
    world_p = started[-1][1]
    assert world_p.stdin is not None
    world_p.stdin.write(b"go\n")
    world_p.stdin.flush()


def _start_shells(procs: list[tuple[str, subprocess.Popen]], run: str, ep: str, robots: int, time_limit: float,
                  env: dict[str, str], logs: Path, shells: Path | None = None) -> None:
    """The real shells with null cores (bench/floor_cores.py), the world last; ``shells``: those of
    another checkout (its code first on the path)."""
    tree = shells if shells is not None else REPO
    env = dict(env, PYTHONPATH=str(tree))
    common = ["--run", run, "--scenario", str(SCENARIO), "--seed", "1", "--set", f"robots.count={robots}",
              "--set", f"world.time_limit={time_limit:.1f}", "--set", f"world.step_timeout={STEP_TIMEOUT}",
              "--connect", ep, "--no-record", "--sched", "batch", "--log-level", "WARNING", "--incarnation", "1"]
    roles = [("coordinator", ["coordinator"])] + \
        [("agent", ["agent", "--id", str(r)]) for r in range(robots)] + [("world", ["world"])]
    for role, pre in roles:
        err = open(logs / f"{role}-{len(procs)}.log", "wb")  # noqa: SIM115 - the child holds it
        try:
            procs.append((role, subprocess.Popen([sys.executable, str(CORES), *pre, *common], cwd=tree,
                                                 env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                 stderr=err)))
        finally:
            err.close()


def _tails(logs: Path) -> str:
    """The last lines of the shells' stderr (why a floor run failed)."""
    out = []
    for f in sorted(logs.glob("*.log")):
        lines = f.read_text(errors="replace").strip().splitlines()[-3:]
        if lines:
            out.append(f"{f.stem}: " + " | ".join(lines))
    return ("; " + "; ".join(out)) if out else ""


def _start_bridge(run: str, ep: str, robots: int, env: dict[str, str], rate: float | None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hysense.bridge", "--run", run, "--connect", ep, "--scenario",
                             str(SCENARIO),
                             "--seed", "1", "--set", f"robots.count={robots}", "--no-record", "--sched", "batch",
                             "--log-level", "WARNING", *(["--rate", str(rate)] if rate is not None else [])],
                            cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)


def _wait_ros_node(bus: Bus, timeout: float = 30.0) -> None:
    """Until the bridge's ROS node token is seen (its subscriptions are declared before it)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any("/NN/" in str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
               if r.ok is not None):
            time.sleep(0.5)  # and its publishers
            return
        time.sleep(0.2)
    raise RuntimeError("the bridge did not start")


def run(json_out: bool, argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.bench_floor", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", default="3,16", help="robot counts, comma-separated")
    ap.add_argument("--ticks", type=int, default=300, help="measured ticks per run")
    ap.add_argument("--warmup", type=int, default=30, help="ticks before the measured ones")
    ap.add_argument("--shells", type=Path, default=None, metavar="DIR",
                    help="the shells (world, coordinator, agents) of another checkout, e.g. a baseline worktree")
    ap.add_argument("--bridge", action="store_true",
                    help="measure with and without the ROS 2 bridge (instead of ours and raw), alternating")
    ap.add_argument("--no-consumer", action="store_true",
                    help="with --bridge: nothing subscribes to the ROS topics (a viewer on another machine)")
    ap.add_argument("--ros2-rate", type=float, default=None, metavar="HZ",
                    help="with --bridge: the bridge's rate of the per-tick topics (default its own, 20 Hz of wall "
                         "time; 0: every tick)")
    a = ap.parse_args(argv)
    try:
        counts = [int(x) for x in a.robots.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--robots {a.robots!r}: expected robot counts such as 3,16")
    if not counts or any(n < 1 for n in counts) or a.ticks < 1 or a.warmup < 1:
        ap.error("--robots, --ticks and --warmup must be positive")
    if a.shells is not None and not (a.shells / "world" / "node.py").is_file():
        ap.error(f"--shells {a.shells}: not a hysense checkout (no world/node.py)")
    if a.ros2_rate is not None and not 0 <= a.ros2_rate <= 1000:
        ap.error(f"--ros2-rate {a.ros2_rate}: expected 0 (every tick) to 1000 Hz")
    dt = scenario(1).world.dt
    res: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    other = "bridge" if a.bridge else "raw"
    for i, n in enumerate(counts):  # ours and raw (or bridge) alternate which goes first
        for mode in (("ours", other) if i % 2 == 0 else (other, "ours")):
            (raw if mode == other else res)[str(n)] = measure(n, a.ticks, a.warmup, dt, raw=mode == "raw",
                                                              bridge=mode == "bridge", consumer=not a.no_consumer,
                                                              rate=a.ros2_rate, shells=a.shells)
    if a.bridge:
        out = {"rtf": {n: r["rtf"] for n, r in res.items()}, "bridge_rtf": {n: r["rtf"] for n, r in raw.items()},
               "tick_ms": {n: r["tick_ms"] for n, r in res.items()},
               "bridge_tick_ms": {n: r["tick_ms"] for n, r in raw.items()},
               "bridge_cost": {n: round(raw[n]["tick_ms"] / res[n]["tick_ms"] - 1, 4) for n in res},
               "runs": res, "bridge_runs": raw, "ticks": a.ticks, "warmup": a.warmup, "ros2_rate": a.ros2_rate,
               "date": time.strftime("%Y-%m-%d %H:%M"),
               "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load1": os.getloadavg()[0]}}
        if json_out:
            print(json.dumps(out, indent=1))
        return out
    out = {"rtf": {n: r["rtf"] for n, r in res.items()}, "raw_rtf": {n: r["rtf"] for n, r in raw.items()},
           "runs": res, "raw_runs": raw, "ticks": a.ticks, "warmup": a.warmup,
           "shells": str(a.shells) if a.shells is not None else None,
           "date": time.strftime("%Y-%m-%d %H:%M"),
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load1": os.getloadavg()[0]}}
    if json_out:
        print(json.dumps(out, indent=1))
    else:
        for count in res:
            for name, r in (("ours", res[count]), ("raw", raw[count])):
                per = ", ".join(f"{role} {ms:.2f}" for role, ms in r["cpu_ms_per_tick"].items())
                print(f"{count:>3} robots, {name:<4}: RTF {r['rtf']:.1f} ({r['tick_ms']:.2f} ms a tick); "
                      f"CPU ms per tick: {per}; total {r['cpu_ms_per_tick_total']:.2f}")
    return out


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if "--role" in argv:
        return floor_raw.main(argv)
    json_out = "--json" in argv
    run(json_out, [x for x in argv if x != "--json"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

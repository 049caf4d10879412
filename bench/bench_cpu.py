"""``python -m hysense.bench.bench_cpu [--json] [--robots N] [--seed S]``: CPU time per tick of every process.

Two lockstep runs of the paper scenario that differ only in length (``world.time_limit`` 20 and
120 s, goal all 12 targets and τ as high as allowed so that both end at the time limit), each a fresh
``python -m hysense.launch run … --no-record`` subprocess (``bench_scale.long_mission``). Each process's CPU
time (user + system, from wait4's rusage: ``result.json`` ``processes[].cpu_s``) in the long run less
that in the short run,
over the ticks between them, is its CPU per tick with start-up and shut-down cancelled out. On a
machine that others load this is steadier than wall time; the real-time factor of the long run is
printed beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from hysense.bench.bench_scale import long_mission

MIN_TICKS = 400  # with 16 robots the long run ends at the goal 70 ticks after the short one: results
# of −10 to 72 ms per tick from the same command (BENCHMARKS.md, Scale)


def per_tick(short: dict, long: dict) -> dict[str, list[float]]:
    """ms of CPU per tick per process, by role (in the order the runs list them)."""
    ticks = long["ticks"] - short["ticks"]
    if ticks <= 0:
        raise ValueError("the long run has no more ticks than the short one (did it end at the goal?)")
    if ticks < MIN_TICKS:
        raise ValueError(f"only {ticks} ticks between the two runs (the long one ended at the goal at tick "
                         f"{long['ticks']}): too few to tell CPU per tick from start-up noise; need {MIN_TICKS}")
    out: dict[str, list[float]] = {}
    for a, b in zip(short["processes"], long["processes"], strict=True):
        if (a["role"], a["id"]) != (b["role"], b["id"]):
            raise ValueError("the two runs list different processes")
        out.setdefault(a["role"], []).append(round((b["cpu_s"] - a["cpu_s"]) / ticks * 1e3, 3))
    return out


def run(json_out: bool = False, argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.bench_cpu")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hysense-cpu-") as tmp:
        short = long_mission(a.robots, a.seed, 20.0, Path(tmp) / "short")
        long = long_mission(a.robots, a.seed, 120.0, Path(tmp) / "long")
    roles = per_tick(short, long)
    out = {"robots": a.robots, "seed": a.seed, "cpu_ms_per_tick": roles,
           "total_ms_per_tick": round(sum(sum(v) for v in roles.values()), 3),
           "rtf_long": round(long["sim_time"] / long["mission_wall"], 2), "ticks": [short["ticks"], long["ticks"]],
           "trajectory_hash": long["trajectory_hash"], "load1": round(os.getloadavg()[0], 2)}
    if json_out:
        print(json.dumps(out, indent=1))
    else:
        for role, v in roles.items():
            print(f"{role:<12} " + " ".join(f"{x:.2f}" for x in v) + " ms/tick")
        print(f"total {out['total_ms_per_tick']:.2f} ms of CPU per tick; real-time factor {out['rtf_long']}")
    return out


if __name__ == "__main__":
    run(json_out="--json" in sys.argv, argv=[x for x in sys.argv[1:] if x != "--json"])

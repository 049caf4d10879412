"""``python -m hysense.bench.bench_sense [--json] [--robots 3,16] [--ticks N]``: the world's per-tick sensing
and physics of the paper scenario, in one process (no bus): the two pieces of the world's work that
every lockstep tick waits for.

For each robot count, ``WorldSim`` of scenarios/paper.toml (seed 1) alternates ``sense()`` (range fans,
both FOVs with line of sight, neighbours, measurements, the Observation messages) and ``step()`` (the
robots drive fixed arcs, changed every 2 s) for ``--ticks`` ticks; the median time of each and a hash
of every Observation's bytes (so two versions of the code can be checked to sense the same) are
reported, as ``sense_us``, ``step_us`` and ``obs_hash`` per robot count.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.runtime.scenario import load_scenario  # noqa: E402
from hysense.world.sim import WorldSim  # noqa: E402


def measure(robots: int, ticks: int) -> dict:
    sc = load_scenario(REPO / "scenarios" / "paper.toml", seed=1, overrides=[f"robots.count={robots}"])
    sim = WorldSim(sc)
    t_sense, t_step = [], []
    h = hashlib.sha256()
    for k in range(ticks):
        t0 = time.perf_counter()
        obs = sim.sense()
        t1 = time.perf_counter()
        sim.step({r: (0.5, 0.1 * ((k // 20) % 3 - 1)) for r in range(robots)})
        t2 = time.perf_counter()
        t_sense.append(t1 - t0)
        t_step.append(t2 - t1)
        for o in obs:
            h.update(o.encode())
    return {"sense_us": round(float(np.median(t_sense)) * 1e6, 1), "step_us": round(float(np.median(t_step)) * 1e6, 1),
            "obs_hash": h.hexdigest()[:16]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.bench_sense", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--robots", default="3,16")
    ap.add_argument("--ticks", type=int, default=400)
    a = ap.parse_args(argv)
    out = {str(n): measure(n, a.ticks) for n in map(int, a.robots.split(","))}
    res = {"by_robots": out, "ticks": a.ticks,
           "machine": {"python": platform.python_version(), "load1": round(__import__("os").getloadavg()[0], 2)}}
    if a.json:
        print(json.dumps(res))
    else:
        for n, r in out.items():
            print(f"{n:>3} robots: sense {r['sense_us']:8.1f} µs, step {r['step_us']:7.1f} µs (median), "
                  f"observations {r['obs_hash']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m hysense.bench.timeline DIR [--json]``: where a lockstep tick's wall time goes.

Reads the ``*.trace`` files a run leaves with ``HYSENSE_TRACE=DIR`` set (runtime/trace.py: every
process on one machine, so one monotonic clock) and reports, over the ticks of the run (the first
tenth and the last five left out: start-up and the end), the median and mean of each stretch:

- world: ``sense`` (sensing), ``publish`` (the observations and the Tick put), ``wait`` (until the last
  command is in), ``step`` (from the barrier to the next tick's sensing: physics and bookkeeping);
- ``obs transit``: from the world's end of sensing to the agent's decoded observation (the puts before
  it, the router, the receiving thread), per agent-tick;
- ``obs → act``: from the decoded observation to acting on it (a hand-off to the loop's thread, a
  wait for the plan), per agent-tick; ``decide``: from acting to the command sent;
- ``cmd transit``: from the agent's command put to its arrival at the world, per agent-tick, and
  ``agents``: from the world's end of publishing to the last command in (the slowest agent);
- coordinator ``plan``: from the last report in to the plan sent; ``plan lead``: how long before
  the agent's Observation k+1 its Plan k arrived (negative: the agent waited for it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def load(d: Path) -> dict[str, dict[tuple[str, int], int]]:
    """Events per process (``role-id``): (event, k) → ns (the first occurrence)."""
    out: dict[str, dict[tuple[str, int], int]] = {}
    for f in sorted(d.glob("*.trace")):
        role_id = f.stem.rsplit("-", 1)[0]
        ev: dict[tuple[str, int], int] = {}
        for line in f.read_text().splitlines():
            t, name, k = line.split()
            if name != "dropped":
                ev.setdefault((name, int(k)), int(t))
        out[role_id] = ev
    return out


def stretches(procs: dict[str, dict[tuple[str, int], int]]) -> dict[str, list[float]]:
    """Each stretch's samples in µs."""
    world = next((ev for p, ev in procs.items() if p.startswith("world-")), None)
    if world is None:
        raise SystemExit("no world trace in this directory")
    coord = next((ev for p, ev in procs.items() if p.startswith("coordinator-")), {})
    agents = {int(p.split("-", 1)[1]): ev for p, ev in procs.items() if p.startswith("agent-")}
    ks = sorted(k for (n, k) in world if n == "sense")
    ks = ks[len(ks) // 10: -5] if len(ks) > 20 else ks
    s: dict[str, list[float]] = defaultdict(list)

    def add(name: str, a: int | None, b: int | None) -> None:
        if a is not None and b is not None:
            s[name].append((b - a) / 1e3)

    for k in ks:
        w = {n: world.get((n, k)) for n in ("sense", "sensed", "published", "cmds", "step")}
        add("world: sense", w["sense"], w["sensed"])
        add("world: publish", w["sensed"], w["published"])
        add("world: wait for commands", w["published"], w["cmds"])
        add("world: step (barrier to next sensing)", w["cmds"], world.get(("sense", k + 1)))
        add("tick", w["sense"], world.get(("sense", k + 1)))
        for r, ev in agents.items():
            add("agent: obs transit (sensed to decoded)", w["sensed"], ev.get(("obs", k)))
            add("agent: obs to act", ev.get(("obs", k)), ev.get(("act", k)))
            add("agent: decide (act to command sent)", ev.get(("act", k)), ev.get(("cmd", k)))
            add("agent: cmd transit (sent to world)", ev.get(("cmd", k)), world.get((f"cmd/{r}", k)))
            add("agent: plan lead (Plan k-1 before Observation k)", ev.get(("plan", k - 1)), ev.get(("obs", k)))
        add("coordinator: reports in to plan sent", coord.get(("reports", k)), coord.get(("plan", k)))
    return s


def summary(d: Path) -> dict[str, dict[str, float]]:
    out = {}
    for name, xs in stretches(load(d)).items():
        out[name] = {"p50_us": round(statistics.median(xs), 1), "mean_us": round(statistics.mean(xs), 1),
                     "n": len(xs)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.timeline", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", type=Path, help="the HYSENSE_TRACE directory of one run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = summary(a.dir)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        for name, v in res.items():
            print(f"{name:52s} p50 {v['p50_us']:8.1f} µs   mean {v['mean_us']:8.1f} µs   n={v['n']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

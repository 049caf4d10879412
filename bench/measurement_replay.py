"""``python -m hysense.bench.measurement_replay SWEEP_DIR CONDITION…``: where a condition spends its accurate
measurements, and what each one was worth.

For every run of each condition in a sweep directory, every measurement the agents logged
(``state/agent-*.msgpack``) up to the mission's end is fused again in time order (by tick, then id) from
the targets' starting beliefs (prior knowledge and survey), as the coordinator fuses them (1), in a
``coordinator.registry.Registry`` built from the run's scenario. Before each accurate measurement is
fused, its target's state is read: its information value V (the paper's conditional mutual
information, bits), whether it was already classified (max_x b(x) ≥ τ) and whether it was already
measured. Printed per condition, over all runs:

- accurate readings per run, and the group's distance per accurate reading (m);
- mean V of the readings taken (what the policy expected to learn), and the share of readings whose
  V was below 0.05 bit (a target the accurate sensor can hardly tell apart: buried, or settled);
- the share of readings of a target already classified, and of one already measured before;
- W1 − W0 per run and per accurate reading (what the readings bought in η's numerator).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.agents.log import MeasurementLog  # noqa: E402
from hysense.coordinator import info  # noqa: E402
from hysense.coordinator.registry import Registry  # noqa: E402
from hysense.runtime.agentlog import LOG_GLOB  # noqa: E402
from hysense.runtime.scenario import load_scenario  # noqa: E402

LOW_V = 0.05  # bits


def replay(run_dir: Path) -> dict[str, float]:
    """One run: its accurate readings with their V, and W1 − W0 and D from its result."""
    res = json.loads((run_dir / "result.json").read_text())
    sc = load_scenario(run_dir / "scenario.json")
    reg = Registry.from_scenario(sc.public())
    table = reg.model.table("accurate")
    ms = [m for f in sorted((run_dir / "state").glob(LOG_GLOB))
          for m in MeasurementLog(0, f).snapshot().measurements]
    ms = sorted({m.id: m for m in ms if m.k <= res.get("ticks", 1 << 62)}.values(), key=lambda m: (m.k, m.id))
    out = {"accurate": 0, "v_sum": 0.0, "low_v": 0, "of_classified": 0, "remeasured": 0,
           "gain": res["W1"] - res["W0"], "distance": res["distance"]}
    measured: set[int] = set()
    for m in ms:
        if m.sensor == "accurate":
            b = reg.start_belief(m.target) if m.target not in reg.targets else reg.targets[m.target].belief
            v = info.info_value(b.belief, table, b.condition, reg.model.cond_prior)
            out["accurate"] += 1
            out["v_sum"] += v
            out["low_v"] += int(v < LOW_V)
            out["of_classified"] += int(b.top >= reg.tau)
            out["remeasured"] += int(m.target in measured)
            measured.add(m.target)
        reg.add((), (), [m], k=m.k)
    return out


def summarize(runs: list[dict[str, float]]) -> dict[str, float]:
    n = len(runs)
    acc = sum(r["accurate"] for r in runs)
    return {"runs": n, "accurate_per_run": acc / n,
            "distance_per_reading": sum(r["distance"] for r in runs) / max(acc, 1),
            "mean_v": sum(r["v_sum"] for r in runs) / max(acc, 1),
            "low_v_share": sum(r["low_v"] for r in runs) / max(acc, 1),
            "of_classified_share": sum(r["of_classified"] for r in runs) / max(acc, 1),
            "remeasured_share": sum(r["remeasured"] for r in runs) / max(acc, 1),
            "gain_per_run": sum(r["gain"] for r in runs) / n,
            "gain_per_reading": sum(r["gain"] for r in runs) / max(acc, 1),
            "distance_per_run": sum(r["distance"] for r in runs) / n}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.measurement_replay")
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("conditions", nargs="+")
    ap.add_argument("--json", action="store_true", help="one JSON object per condition")
    a = ap.parse_args(argv)
    for cond in a.conditions:
        runs = [replay(rd) for rd in sorted((a.sweep_dir / "runs" / cond).glob("s*"))
                if (rd / "result.json").exists()]
        if not runs:
            print(f"{cond}: no runs under {a.sweep_dir / 'runs' / cond}")
            continue
        s = summarize(runs)
        if a.json:
            print(json.dumps({"condition": cond, **{k: round(v, 4) for k, v in s.items()}}))
            continue
        print(f"{cond}: {s['runs']} runs; {s['accurate_per_run']:.1f} accurate readings a run, "
              f"{s['distance_per_reading']:.1f} m a reading; mean V {s['mean_v']:.3f} bit, "
              f"{100 * s['low_v_share']:.0f} % below {LOW_V} bit; {100 * s['of_classified_share']:.0f} % of a "
              f"classified target, {100 * s['remeasured_share']:.0f} % of one measured before; "
              f"W1 − W0 {s['gain_per_run']:.2f} a run, {s['gain_per_reading']:.3f} a reading; "
              f"D {s['distance_per_run']:.1f} m a run")


if __name__ == "__main__":
    main()

"""``python -m bench.measurement_replay SWEEP_DIR CONDITION…``: where a condition spends its accurate
measurements.

For every run of each condition in a sweep directory, every measurement the agents logged
(``state/agent-*.log``) is fused again in time order (by tick, then id) from the scenario's prior,
as the coordinator fuses them (1). Printed per condition: accurate measurements per run, per
classified target (W1), the share of them taken of a target already classified (max_x b(x) ≥ τ
before that measurement was fused), and the group's distance per accurate measurement.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from agents.log import MeasurementLog  # noqa: E402
from coordinator.fusion import TargetBelief  # noqa: E402
from runtime.scenario import load_scenario  # noqa: E402
from runtime.sensor_model import SensorModel  # noqa: E402


def replay(run_dir: Path) -> dict[str, float]:
    """One run: its accurate measurements, those of an already classified target, W1 and D."""
    res = json.loads((run_dir / "result.json").read_text())
    sc = load_scenario(run_dir / "scenario.json")
    model = SensorModel.from_cfg(sc.sensor_model)
    ms = [m for f in sorted((run_dir / "state").glob("agent-*.log"))
          for m in MeasurementLog(0, f).snapshot().measurements]
    ms.sort(key=lambda m: (m.k, m.id))
    prior = np.asarray(sc.sensor_model.prior, dtype=float)
    beliefs: dict[int, TargetBelief] = {}
    n_acc = n_done = 0
    for m in ms:
        b = beliefs.setdefault(m.target, TargetBelief.from_prior(prior))
        if m.sensor == "accurate":
            n_acc += 1
            n_done += int(float(b.belief.max()) >= sc.coordinator.tau)
        b.add(model, m)
    return {"accurate": n_acc, "of_classified": n_done, "W1": res["W1"], "distance": res["distance"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.measurement_replay")
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("conditions", nargs="+")
    a = ap.parse_args(argv)
    for cond in a.conditions:
        runs = [replay(rd) for rd in sorted((a.sweep_dir / "runs" / cond).glob("s*"))]
        if not runs:
            print(f"{cond}: no runs under {a.sweep_dir / 'runs' / cond}")
            continue
        acc = sum(r["accurate"] for r in runs)
        print(f"{cond}: {len(runs)} runs; accurate measurements per run {acc / len(runs):.1f}, "
              f"per classified target {acc / max(sum(r['W1'] for r in runs), 1):.1f}, "
              f"of a target already classified {100 * sum(r['of_classified'] for r in runs) / max(acc, 1):.0f} %, "
              f"distance per accurate measurement {sum(r['distance'] for r in runs) / max(acc, 1):.1f} m")


if __name__ == "__main__":
    main()

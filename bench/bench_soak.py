"""``hysense bench soak``: a randomized fault soak of whole lockstep missions.

Each seed draws its own fault schedule (``schedule``): drop, delay and duplicate rates on the reports,
commands, observations and plans, and for some seeds a kill of the coordinator, of an agent or of both
with the restart policies that bring them back. Every run is a ``hysense run`` of the paper scenario
with that seed and schedule (``world.step_timeout`` raised so that a loaded machine holds no tick);
a run with message faults only is run a second time without faults, and its trajectory hash must be
the fault-free one (gap repair delivers what was lost, so the trajectory cannot change).

What a run must show: it completes, with 0 lost and 0 unreported measurements, 0 collisions, and exit
status 0; a message-only run, the fault-free hash. The table and the verdict are printed; the result
(``--json``) holds every run.

``hysense bench soak [--seeds 900,901,…] [--robots N] [--timeout S]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
PAPER = REPO / "scenarios" / "paper.toml"
SEEDS = tuple(range(900, 910))  # outside the seeds the tests and the sweeps use (0–19, 200–219)
KEYS = ("robot/*/report", "robot/*/cmd", "robot/*/obs", "coord/plan")
KILLS = ("none", "coordinator", "agent", "both", "none")  # by seed mod 5: 2 in 5 runs message-only


def schedule(seed: int, robots: int = 3) -> tuple[str, list[str], list[str]]:
    """(kind, --fault specs, --restart policies) of one seed: random message faults on every key kind,
    and a kill of the coordinator, an agent, or both (kind ``messages``: no kill)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x50AC]))
    faults: list[str] = []
    for key in KEYS:
        if rng.random() < 0.6:
            faults.append(f"drop:{key}:{rng.uniform(0.01, 0.15):.3f}")
        if rng.random() < 0.4:
            faults.append(f"delay:{key}:{int(rng.integers(1, 30))}")
        if rng.random() < 0.4:
            faults.append(f"duplicate:{key}:{rng.uniform(0.05, 0.3):.3f}")
    kill = KILLS[seed % len(KILLS)]
    restart: list[str] = []
    if kill in ("coordinator", "both"):
        faults.append(f"kill:coordinator@{rng.uniform(3.0, 9.0):.1f}")
        restart.append("coordinator=on-failure")
    if kill in ("agent", "both"):
        faults.append(f"kill:agent:{int(rng.integers(0, robots))}@{rng.uniform(4.0, 10.0):.1f}")
        restart.append("agent=on-failure")
    return ("messages" if kill == "none" else f"kill {kill}"), faults, restart


def one_run(seed: int, faults: list[str], restart: list[str], robots: int, out: Path, timeout: float
            ) -> dict[str, Any]:
    argv = [sys.executable, "-m", "hysense.launch", "run", str(PAPER), "--seed", str(seed), "--robots", str(robots),
            "--no-record", "--quiet", "--set", "world.step_timeout=30", "--out", str(out)]
    for f in faults:
        argv += ["--fault", f]
    for r in restart:
        argv += ["--restart", r]
    try:
        p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                           env=dict(os.environ, PYTHONPATH=str(REPO)))
        code, err = p.returncode, p.stderr
    except subprocess.TimeoutExpired:
        code, err = None, f"timed out after {timeout:.0f} s"
    try:
        r = json.loads((out / "result.json").read_text())
    except (OSError, ValueError):
        return {"code": code, "error": err.strip().splitlines()[-1:] if err else "no result.json"}
    return {"code": code, "completed": r.get("completed"), "reason": r.get("reason"),
            "lost": r.get("lost_measurements"), "unreported": r.get("unreported_measurements"),
            "gone": r.get("gone_with_agents"),
            "collisions": r.get("collisions"), "held_ticks": r.get("held_ticks"),
            "hash": r.get("trajectory_hash"), "sim_time": r.get("sim_time"), "wall_time": r.get("wall_time"),
            "lost_sample": r.get("lost_sample"), "failed": [k for k, v in (r.get("invariants") or {}).items()
                                                            if v is False]}


def verdict(row: dict[str, Any]) -> list[str]:
    """What is wrong with one soak run (empty: it passed)."""
    run = row["run"]
    bad = []
    if run.get("error"):
        bad.append(f"no result ({run['error']})")
        return bad
    if not run.get("completed"):
        bad.append(f"not completed ({run.get('reason')})")
    for key in ("lost", "unreported", "collisions", "held_ticks"):
        if run.get(key) != 0:
            bad.append(f"{key}={run.get(key)}")
    if run.get("code") != 0:
        bad.append(f"exit {run.get('code')}")
    base = row.get("baseline")
    if base is not None and base.get("hash") != run.get("hash"):
        bad.append("hash differs from the fault-free run")
    return bad


def run(json_out: bool = False, argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="hysense bench soak")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="comma-separated seeds")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=600.0, help="wall seconds per run")
    a = ap.parse_args(argv or [])
    seeds = [int(x) for x in a.seeds.split(",") if x.strip()]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="hs-soak-") as tmp:
        for seed in seeds:
            kind, faults, restart = schedule(seed, a.robots)
            row: dict[str, Any] = {"seed": seed, "kind": kind, "faults": faults, "restart": restart}
            row["run"] = one_run(seed, faults, restart, a.robots, Path(tmp) / f"s{seed}", a.timeout)
            if kind == "messages":
                row["baseline"] = one_run(seed, [], [], a.robots, Path(tmp) / f"s{seed}-clean", a.timeout)
            row["problems"] = verdict(row)
            rows.append(row)
            r = row["run"]
            print(f"seed {seed} {kind:<16} lost={r.get('lost')} unreported={r.get('unreported')} "
                  f"gone={r.get('gone')} "
                  f"collisions={r.get('collisions')} held={r.get('held_ticks')} exit={r.get('code')} "
                  f"{'hash=fault-free' if kind == 'messages' and not row['problems'] else ''} "
                  f"{'OK' if not row['problems'] else 'FAIL: ' + '; '.join(row['problems'])}",
                  file=sys.stderr, flush=True)
    passed = sum(1 for r in rows if not r["problems"])
    return {"runs": rows, "passed": passed, "total": len(rows), "ok": passed == len(rows)}


if __name__ == "__main__":
    res = run(argv=sys.argv[1:])
    print(json.dumps(res, indent=1))
    raise SystemExit(0 if res["ok"] else 1)

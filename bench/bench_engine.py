"""``hysense bench engine``: the in-process engine against the distributed lockstep, same sitting.

1. One mission (the paper scenario, seed ``--seed``, unrecorded, lockstep, world.step_timeout = 30)
   with 3 and 16 robots, ``--pairs`` times each way in alternating order: the wall time of
   ``hysense run`` from start to exit, and its CPU seconds (user + system of the run and every process
   it started, from wait4's rusage). The two runs of a pair must give the same trajectory hash (it is
   checked and reported).
2. A sweep of ``--seeds`` seeds (condition ``info-known``, 3 robots, unrecorded) each way, with every
   ``--jobs`` value given: the sweep's wall time, and the best ``--jobs`` of each engine. The goal: the
   local sweep in at most half the distributed sweep's wall time (``ratio`` = local / distributed at
   each engine's best ``--jobs``).

``--matrix FILE`` instead runs the hash matrix: for seeds 0…``--matrix-seeds``−1, 3 and 16 robots, the
paper and survey scenarios × conditions info-known, greedy-nearest, info-voi, and the paper scenario
under info-blind (frontier exploration, targets and obstacles unknown), one local and one distributed
run each; a JSON line per case is appended to FILE as it finishes (a case already in FILE is skipped:
the matrix resumes), with both hashes, whether they are equal and the distributed run's held ticks.

The machine's load average is reported before and after each part: other work on the machine makes
both engines slower, the distributed one more (it has more processes to schedule).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "paper.toml"
ENGINES = ("local", "distributed")
COMMON = ("--no-record", "--quiet", "--set", "world.step_timeout=30")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def mission(engine: str, robots: int, seed: int, out: Path) -> dict[str, Any]:
    """One ``hysense run --engine ENGINE``: wall and CPU seconds, and its trajectory hash."""
    cmd = [sys.executable, "-m", "hysense.launch", "run", str(SCENARIO), "--robots", str(robots), "--seed", str(seed),
           "--engine", engine, "--out", str(out), *COMMON]
    cpu0, t0 = _children_cpu(), time.monotonic()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=3600)
    wall, cpu = time.monotonic() - t0, _children_cpu() - cpu0
    if p.returncode != 0:
        raise RuntimeError(f"{engine} run failed ({p.returncode}): {p.stderr[-1500:]}")
    import json

    res = json.loads((out / "result.json").read_text())
    return {"wall": round(wall, 3), "cpu": round(cpu, 3), "hash": res["trajectory_hash"],
            "held_ticks": res["held_ticks"], "ticks": res["ticks"]}


def sweep(engine: str, seeds: int, jobs: int, out: Path) -> float:
    """One ``hysense sweep --engine ENGINE --jobs J`` of ``seeds`` seeds: its wall time."""
    cmd = [sys.executable, "-m", "hysense.launch", "sweep", str(SCENARIO), "--seeds", str(seeds), "--conditions",
           "info-known", "--robots", "3", "--engine", engine, "--jobs", str(jobs), "-o", str(out), *COMMON]
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=7200)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{engine} sweep failed ({p.returncode}): {p.stderr[-1500:]}")
    return round(wall, 1)


def matrix_cases(seeds: int) -> list[tuple[str, str, int, int]]:
    """(scenario, condition, robots, seed), seed-major: a matrix cut short still spans every case."""
    cases = []
    for seed in range(seeds):
        for robots in (3, 16):
            for scen in ("paper.toml", "survey.toml"):
                cases += [(scen, c, robots, seed) for c in ("info-known", "greedy-nearest", "info-voi")]
            cases.append(("paper.toml", "info-blind", robots, seed))
    return cases


def hash_matrix(path: Path, seeds: int) -> dict[str, Any]:
    """Run the matrix (module docstring) into ``path``; the counts of equal and unequal cases."""
    import json

    done: set[tuple] = set()
    if path.exists():
        for line in path.read_text().splitlines():
            row = json.loads(line)
            done.add((row["scenario"], row["condition"], row["robots"], row["seed"]))
    tmp = Path(tempfile.mkdtemp(prefix="hysense-hash-matrix-"))
    try:
        for case in matrix_cases(seeds):
            if case in done:
                continue
            scen, cond, robots, seed = case
            res = {}
            for e in ENGINES:
                out = tmp / e
                cmd = [sys.executable, "-m", "hysense.launch", "run", str(REPO / "scenarios" / scen), "--condition",
                       cond,
                       "--robots", str(robots), "--seed", str(seed), "--engine", e, "--out", str(out), *COMMON]
                t0 = time.monotonic()
                p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=3600)
                r = json.loads((out / "result.json").read_text()) if (out / "result.json").exists() else {}
                res[e] = {"exit": p.returncode, "hash": r.get("trajectory_hash"), "held": r.get("held_ticks"),
                          "ticks": r.get("ticks"), "wall": round(time.monotonic() - t0, 2)}
                shutil.rmtree(out, ignore_errors=True)
            row = {"scenario": scen, "condition": cond, "robots": robots, "seed": seed,
                   "same": res["local"]["hash"] is not None and res["local"]["hash"] == res["distributed"]["hash"],
                   **{e: res[e] for e in ENGINES}}
            with open(path, "a") as fh:
                fh.write(json.dumps(row) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    return {"cases": len(rows), "same": sum(r["same"] for r in rows),
            "different": [r for r in rows if not r["same"]]}


def run(json_out: bool = False, argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="hysense bench engine", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="3,16", help="robot counts of part 1 (default 3,16)")
    ap.add_argument("--pairs", type=int, default=3, help="runs each way per robot count (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=20, help="seeds of the sweep of part 2 (0: skip it)")
    ap.add_argument("--jobs", default="1,2", help="the sweep's --jobs values to try (default 1,2)")
    ap.add_argument("--matrix", type=Path, metavar="FILE", help="run the hash matrix into FILE instead")
    ap.add_argument("--matrix-seeds", type=int, default=10, help="seeds of the hash matrix (default 10)")
    a = ap.parse_args(argv or [])
    if a.matrix is not None:
        return hash_matrix(a.matrix, a.matrix_seeds)
    robots = [int(x) for x in a.robots.split(",") if x]
    jobs = [int(x) for x in a.jobs.split(",") if x]
    tmp = Path(tempfile.mkdtemp(prefix="hysense-bench-engine-"))
    out: dict[str, Any] = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                       "python": platform.python_version()},
                           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "missions": {}}
    try:
        out["load_before"] = round(os.getloadavg()[0], 2)
        for n in robots:
            rows: dict[str, list[dict[str, Any]]] = {e: [] for e in ENGINES}
            for i in range(a.pairs):
                order = ENGINES if i % 2 == 0 else ENGINES[::-1]
                for e in order:
                    rows[e].append(mission(e, n, a.seed, tmp / f"m{n}-{i}-{e}"))
            same = all(x["hash"] == y["hash"] for x, y in zip(rows["local"], rows["distributed"], strict=True))
            med = {e: {"wall": statistics.median(r["wall"] for r in rows[e]),
                       "cpu": statistics.median(r["cpu"] for r in rows[e])} for e in ENGINES}
            out["missions"][str(n)] = {
                "runs": rows, "median": med, "same_hash": same,
                "wall_ratio": round(med["local"]["wall"] / med["distributed"]["wall"], 3),
                "cpu_ratio": round(med["local"]["cpu"] / med["distributed"]["cpu"], 3)}
        out["load_after_missions"] = round(os.getloadavg()[0], 2)
        if a.seeds > 0:
            walls: dict[str, dict[str, float]] = {e: {} for e in ENGINES}
            for j in jobs:
                for e in ENGINES:
                    walls[e][str(j)] = sweep(e, a.seeds, j, tmp / f"s-{e}-j{j}")
                    shutil.rmtree(tmp / f"s-{e}-j{j}", ignore_errors=True)
            best = {e: min(walls[e], key=walls[e].__getitem__) for e in ENGINES}
            out["sweep"] = {"seeds": a.seeds, "walls": walls, "best_jobs": best,
                            "ratio": round(walls["local"][best["local"]] / walls["distributed"][best["distributed"]],
                                           3)}
            out["load_after_sweeps"] = round(os.getloadavg()[0], 2)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out

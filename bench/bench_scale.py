"""``hysense bench scale``: lockstep real-time factor of the paper scenario against robot count.

For each robot count (1, 3, 8, 16) and each topology (every process a client of the router, or
peers meshing directly), one ``hysense run`` of the paper scenario in lockstep, for a fixed stretch
of sim time: the goal is every target and τ is set as high as the scenario allows
(``coordinator.tau=0.99999``) so that runs end at world.time_limit if they can (with τ = 0.95, 16
robots classified all 12 targets within 9 s of sim time); with 8 and 16 robots the beliefs still
reach τ within the time (the accurate sensor drives them to 1), so those runs end at the goal,
after 27–33 s of sim time: each run's ``sim_time`` is reported. The factor is sim
seconds over wall seconds from the first tick to Done (start-up excluded, reported apart); memory
is each role's peak resident set (from wait4's rusage), the largest over processes of that role.

``--baseline DIR`` (another checkout, e.g. a worktree of an older commit) runs the same missions with
that tree's code too, in the same sitting: ``--pairs`` rounds, each running every robot count in both
trees, in alternating order, with ``--rest`` seconds of idle before each run (back-to-back runs load
the machine for the next one). The JSON then has ``baseline`` with per-tree lists of RTF and CPU
seconds (summed over processes, start-up included) per robot count, and their medians.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TAU = 0.99999  # classification threshold as high as allowed (τ < 1): runs last as long as they can


def long_mission(robots: int, seed: int, sim_time: float, out: Path, topology: str = "client",
                 record: bool = False, tree: Path = REPO) -> dict:
    """One fresh ``python -m hysense.launch run`` of the paper scenario in lockstep that lasts as long as it can
    (goal every target, τ = TAU, ``world.time_limit`` = ``sim_time``), with the code of checkout
    ``tree``; its result.json."""
    args = [sys.executable, "-m", "hysense.launch", "run", str(tree / "scenarios" / "paper.toml"), "--robots",
            str(robots),
            "--seed", str(seed), "--quiet", "--topology", topology, "--out", str(out),
            "--set", f"world.time_limit={sim_time}", "--set", "coordinator.goal=12", "--set", f"coordinator.tau={TAU}"]
    if not record:
        args.append("--no-record")
    p = subprocess.run(args, cwd=tree, capture_output=True, text=True, timeout=3600,
                       env=dict(os.environ, PYTHONPATH=str(tree)))
    res = json.loads((out / "result.json").read_text()) if (out / "result.json").exists() else {}
    if not res:
        raise RuntimeError(f"run failed ({p.returncode}): {p.stderr[-2000:]}")
    return res


def one_run(robots: int, topology: str, sim_time: float, seed: int, record: bool, out: Path) -> dict:
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    res = long_mission(robots, seed, sim_time, out, topology, record)
    wall = time.monotonic() - t0
    rss: dict[str, float] = {}
    cpu: dict[str, float] = {}  # CPU seconds per role, the largest over processes (start-up included)
    for proc in res["processes"]:
        rss[proc["role"]] = max(rss.get(proc["role"], 0.0), proc.get("max_rss_mb", 0.0))
        cpu[proc["role"]] = max(cpu.get(proc["role"], 0.0), proc.get("cpu_s", 0.0))
    mission = res.get("mission_wall") or res["wall_time"]
    return {"robots": robots, "topology": topology, "sim_time": res["sim_time"], "mission_wall": mission,
            "startup_wall": res.get("startup_wall"), "total_wall": round(wall, 2),
            "rtf": round(res["sim_time"] / mission, 2) if mission else None, "rss_mb": rss,
            "cpu_s": cpu,
            "ticks": res["ticks"], "collisions": res["collisions"], "trajectory_hash": res.get("trajectory_hash"),
            "load1_before": round(load0, 2), "load1_after": round(os.getloadavg()[0], 2)}


def run(json_out: bool = False, argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="hysense bench scale")
    ap.add_argument("--robots", default="1,3,8,16")
    ap.add_argument("--topologies", default="client,peer")
    ap.add_argument("--sim-time", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--record", action="store_true", help="keep Rerun recording on (default off)")
    ap.add_argument("--baseline", type=Path, help="another checkout to run beside this one (see the module doc)")
    ap.add_argument("--pairs", type=int, default=4, help="with --baseline: rounds of both trees")
    ap.add_argument("--rest", type=float, default=3.0, help="with --baseline: idle seconds before each run")
    a = ap.parse_args(argv or [])
    if a.baseline is not None:
        return compare(a, json_out)
    rows = []
    with tempfile.TemporaryDirectory(prefix="hs-scale-") as tmp:
        for topo in a.topologies.split(","):
            for n in map(int, a.robots.split(",")):
                r = one_run(n, topo, a.sim_time, a.seed, a.record, Path(tmp) / f"{topo}-{n}")
                rows.append(r)
                if not json_out:
                    print(f"{topo:6s} {n:3d} robots: rtf {r['rtf']:6.1f}  mission {r['mission_wall']:6.1f} s  "
                          f"start-up {r['startup_wall']} s  rss {r['rss_mb']}  load {r['load1_before']}–"
                          f"{r['load1_after']}", file=sys.stderr)
    first = a.topologies.split(",")[0]
    out = {
        "rtf": {str(r["robots"]): r["rtf"] for r in rows if r["topology"] == first},
        "rss_mb": {},
        "by_topology": {t: {str(r["robots"]): r["rtf"] for r in rows if r["topology"] == t}
                        for t in a.topologies.split(",")},
        "topology": first,
        "sim_time": a.sim_time,
        "record": a.record,
        "runs": rows,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "date": time.strftime("%Y-%m-%d"),
    }
    for r in rows:
        if r["topology"] == first:
            for role, mb in r["rss_mb"].items():
                out["rss_mb"][role] = max(out["rss_mb"].get(role, 0.0), mb)
    return out


def compare(a: argparse.Namespace, json_out: bool) -> dict:
    """This tree against ``a.baseline``, alternating, for the first topology of ``a.topologies``."""
    base = a.baseline.resolve()
    if not (base / "launch").is_dir():
        raise SystemExit(f"--baseline {base}: not a hysense checkout (no launch/)")
    topo = a.topologies.split(",")[0]
    trees = {"this": REPO, "baseline": base}
    runs: dict[str, dict[str, list[dict]]] = {t: {} for t in trees}
    with tempfile.TemporaryDirectory(prefix="hs-scale-") as tmp:
        for i in range(a.pairs):
            for n in map(int, a.robots.split(",")):
                for name in (("this", "baseline") if i % 2 == 0 else ("baseline", "this")):
                    time.sleep(a.rest)
                    out = Path(tmp) / f"{name}-{n}-{i}"
                    t0 = time.monotonic()
                    res = long_mission(n, a.seed, a.sim_time, out, topo, a.record, tree=trees[name])
                    mission = res.get("mission_wall") or res["wall_time"]
                    row = {"rtf": round(res["sim_time"] / mission, 2), "cpu_s": round(sum(
                        p.get("cpu_s", 0.0) for p in res["processes"]), 2), "ticks": res["ticks"],
                           "trajectory_hash": res.get("trajectory_hash"), "total_wall": round(time.monotonic() - t0, 2),
                           "load1_before": round(os.getloadavg()[0], 2)}
                    runs[name].setdefault(str(n), []).append(row)
                    if not json_out:
                        print(f"round {i} {name:8s} {n:3d} robots: rtf {row['rtf']:6.2f} cpu {row['cpu_s']:6.2f} s "
                              f"hash {str(row['trajectory_hash'])[:8]}", file=sys.stderr)
    summary = {name: {n: {"rtf": [r["rtf"] for r in rs], "cpu_s": [r["cpu_s"] for r in rs],
                          "rtf_median": statistics.median(r["rtf"] for r in rs),
                          "cpu_s_median": statistics.median(r["cpu_s"] for r in rs),
                          "hashes": sorted({str(r["trajectory_hash"]) for r in rs})}
                      for n, rs in by_n.items()} for name, by_n in runs.items()}
    return {"baseline": {"tree": str(base), "topology": topo, "pairs": a.pairs, "rest_s": a.rest,
                         "summary": summary, "runs": runs},
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
            "date": time.strftime("%Y-%m-%d %H:%M")}


if __name__ == "__main__":
    res = run(json_out="--json" in sys.argv, argv=[x for x in sys.argv[1:] if x != "--json"])
    print(json.dumps(res, indent=None if "--json" in sys.argv else 1))

"""``hysense bench faults --gaps``: the lockstep real-time factor under lost messages.

For each ``drop:KEY:P`` of ``--drops`` (default: reports, commands, observations, plans, P = 0.1), a
pair of ``hysense run`` of the paper scenario with the same seed, one fault-free and one with the
drop, back to back (which goes first alternates), in rounds (``--repeats``) whose order of drops
alternates: the machine is shared and its load drifts within minutes, so each drop is compared with
a fault-free run made next to it. Per drop: the RTF (sim seconds over wall seconds from the first
tick to Done, as bench scale), its ratio to its pair's fault-free RTF,
``lost_measurements``, whether the trajectory hash equals its pair's, and how many repair
requests the world and the coordinator sent (with ``--counts``: from their final log lines, at log
level info, which costs RTF of its own). ``--baseline DIR`` runs
the same cases with that checkout's code as well (another tree, e.g. an older commit).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DROPS = ("drop:robot/*/report:0.1", "drop:robot/*/cmd:0.1", "drop:robot/*/obs:0.1", "drop:coord/plan:0.1")
_ASKED = re.compile(r"(\d+) (?:command|report)\(s\) asked for \((\d+) answered, round trip ([0-9.]+) ms\)")


def one(tree: Path, seed: int, fault: str | None, out: Path, extra: list[str]) -> dict:
    args = [sys.executable, "-m", "hysense.launch", "run", str(tree / "scenarios" / "paper.toml"), "--seed", str(seed),
            "--quiet", "--no-record", "--out", str(out), *extra]
    if fault:
        args += ["--fault", fault]
    t0 = time.monotonic()
    p = subprocess.run(args, cwd=tree, capture_output=True, text=True, timeout=3600,
                       env=dict(os.environ, PYTHONPATH=str(tree)))
    path = out / "result.json"
    if not path.exists():
        raise RuntimeError(f"run failed ({p.returncode}): {p.stderr[-2000:]}")
    res = json.loads(path.read_text())
    mission = res.get("mission_wall") or res["wall_time"]
    row = {"fault": fault, "rtf": round(res["sim_time"] / mission, 2), "sim_time": res["sim_time"],
           "mission_wall": mission, "total_wall": round(time.monotonic() - t0, 2),
           "lost_measurements": res["lost_measurements"], "trajectory_hash": res["trajectory_hash"],
           "completed": res["completed"], "load1": round(os.getloadavg()[0], 2),
           "cpu_s": round(sum(p.get("cpu_s", 0.0) for p in res["processes"]), 2)}
    for role in ("world", "coordinator"):
        log = out / "logs" / f"{role}.log"
        m = _ASKED.search(log.read_text()) if log.exists() else None
        if m:
            row[f"{role}_asked"], row[f"{role}_answered"] = int(m[1]), int(m[2])
            row[f"{role}_rtt_ms"] = float(m[3])
    return row


def run(json_out: bool = False, argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="hysense bench faults --gaps")
    ap.add_argument("--seed", type=int, default=331)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--drops", default=",".join(DROPS), help="comma-separated drop specs")
    ap.add_argument("--baseline", type=Path, help="another checkout, run beside this one")
    ap.add_argument("--set", action="append", default=[], help="passed to hysense run --set")
    ap.add_argument("--counts", action="store_true", help="log level info, to count the repair requests")
    a = ap.parse_args(argv or [])
    trees = {"this": REPO} | ({"baseline": a.baseline.resolve()} if a.baseline else {})
    cases: list[str | None] = [None, *a.drops.split(",")]
    extra = [x for s in a.set for x in ("--set", s)] + (["--log-level", "info"] if a.counts else [])
    rounds: dict[str, list[list[dict]]] = {t: [] for t in trees}
    with tempfile.TemporaryDirectory(prefix="hs-gaps-") as tmp:
        for i in range(a.repeats):
            for name, tree in trees.items():
                drops = cases[1:] if i % 2 == 0 else cases[:0:-1]
                rows = []
                for j, fault in enumerate(drops):
                    pair = (None, fault) if (i + j) % 2 == 0 else (fault, None)
                    got = {}
                    for f in pair:
                        row = one(tree, a.seed, f, Path(tmp) / f"{name}-{i}-{j}-{'x' if f else 'free'}", extra)
                        got[f] = row
                        if not json_out:
                            print(f"round {i} {name:8s} {f or 'fault-free':26s} rtf {row['rtf']:6.2f} lost "
                                  f"{row['lost_measurements']} hash {row['trajectory_hash'][:12]} cpu {row['cpu_s']} s "
                                  f"asked {row.get('world_asked')}/{row.get('coordinator_asked')} load {row['load1']}",
                                  file=sys.stderr)
                    free, lossy = got[None], got[fault]
                    lossy["rtf_ratio"] = round(lossy["rtf"] / free["rtf"], 3)
                    lossy["same_hash"] = lossy["trajectory_hash"] == free["trajectory_hash"]
                    lossy["fault_free_rtf"] = free["rtf"]
                    rows.append(lossy)
                rounds[name].append(rows)
    summary = {name: {str(c): {
        "rtf_median": statistics.median(r["rtf"] for rs in rr for r in rs if r["fault"] == c),
        "fault_free_rtf_median": statistics.median(r["fault_free_rtf"] for rs in rr for r in rs if r["fault"] == c),
        "ratio_median": statistics.median(r["rtf_ratio"] for rs in rr for r in rs if r["fault"] == c),
        "ratios": [r["rtf_ratio"] for rs in rr for r in rs if r["fault"] == c],
        "lost_max": max(r["lost_measurements"] for rs in rr for r in rs if r["fault"] == c),
        "same_hash_all": all(r["same_hash"] for rs in rr for r in rs if r["fault"] == c)} for c in cases[1:]}
        for name, rr in rounds.items()}
    return {"date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(), "seed": a.seed, "summary": summary,
            "rounds": rounds}


if __name__ == "__main__":
    print(json.dumps(run(argv=[x for x in sys.argv[1:] if x != "--json"]), indent=1))

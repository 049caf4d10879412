"""``python -m hysense.bench.bench_recording [--json] [--seed S] [--pairs N] [--natural] [--set K=V …]``: what
recording costs.

The same lockstep mission (``hysense run scenarios/paper.toml --seed S --quiet``, each a fresh
``sys.executable -m launch run`` subprocess) with recording and with ``--no-record``, ``--pairs``
times, alternating which goes first so that load from elsewhere on the machine hits both alike.

By default every run has the same length: ``--set world.time_limit=40 --set coordinator.goal=12``
(the goal is all 12 targets, so a run ends at the time limit, 400 ticks), because two runs that end
at different ticks do different work and their wall times do not compare. ``--natural`` runs the
scenario as it is (it ends at the goal, 6 targets).

Reported, as medians over the pairs:

- ``mission_record_s`` / ``mission_norecord_s``: the launcher's mission wall time (result.json
  ``wall_time``: start-up to the end of the shutdown, the recorder's finish included);
- ``total_record_s`` / ``total_norecord_s``: the whole command, start to exit (everything recording
  costs: the records in every process, the recorder process, writing ``run.rrd``);
- ``overhead`` = total_record / total_norecord − 1 (the headline; target ≤ 0.10) and
  ``mission_overhead`` likewise;
- ``cpu_record_s`` / ``cpu_norecord_s`` and ``cpu_overhead``: user + system CPU time of the whole
  process tree (launcher, router, world, coordinator, agents, recorder), from ``RUSAGE_CHILDREN``:
  on a machine that others load, CPU time is steadier than wall time;
- ``ms_per_tick_record`` / ``ms_per_tick_norecord``: mission wall time per tick;
- ``phases``: the launcher's ``startup_wall`` (start to the first tick) and ``mission_wall`` (the
  ticks) with and without recording, where result.json has them;
- ``same_result``: lockstep runs are repeatable, so recording must not change the trajectory hash;
- ``per_process``: for the recorded run, each process's capture file (bytes, records), the size of
  ``run.rrd`` and the recorder's summary (records rendered, its wall time, ``finish_wall``: how long
  the launcher waited for it once the fleet was down).

``--breakdown`` adds, for one more recorded and one more unrecorded run, ``breakdown``: each
process's own CPU time (``RUSAGE_SELF`` at exit) and, in the recorded run, the wall time spent in
each recording call site: the public methods of ``world.viz``, ``coordinator.viz`` and
``agents.viz``, ``open_recording``, and the record stream's ``write``/``write_all`` (the recorder
process's CPU is under ``recorder``). It works
by a ``sitecustomize`` module put first on the children's ``PYTHONPATH`` (the product is not
changed); the timers themselves add a few microseconds per call.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import secrets
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SCENARIO = str(REPO / "scenarios" / "paper.toml")


PROBE = r'''
"""Written by bench/bench_recording.py --breakdown: per-process CPU and recording call timers."""
import atexit, importlib.abc, importlib.util, json, os, resource, sys, time, types

_OUT = os.environ["HS_PROBE_OUT"]
_T = {}
_VIZ = ("hysense.world.viz", "hysense.coordinator.viz", "hysense.agents.viz")


def _timed(f, key):
    def w(*a, **kw):
        t0 = time.perf_counter()
        try:
            return f(*a, **kw)
        finally:
            dt = time.perf_counter() - t0
            n, tot, mx = _T.get(key, (0, 0.0, 0.0))
            _T[key] = (n + 1, tot + dt, max(mx, dt))
    return w


def _patch(module):
    name = module.__name__
    if name == "hysense.runtime.recording":
        orig = module.open_recording

        def open_recording(*a, **kw):
            rec = _timed(orig, "open_recording")(*a, **kw)
            if rec:
                for m in ("write", "write_all"):
                    setattr(rec, m, _timed(getattr(rec, m), "stream." + m))
            return rec
        module.open_recording = open_recording
        return
    for cname, cls in list(vars(module).items()):
        if isinstance(cls, type) and cls.__module__ == name:
            for m, f in list(vars(cls).items()):
                if isinstance(f, types.FunctionType) and not m.startswith("_"):
                    setattr(cls, m, _timed(f, f"{name}.{cname}.{m}"))


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname not in _VIZ + ("hysense.runtime.recording",):
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            sys.meta_path.insert(0, self)
        if spec is None or spec.loader is None:
            return spec
        orig = spec.loader.exec_module

        def exec_module(module, orig=orig):
            orig(module)
            _patch(module)
        spec.loader.exec_module = exec_module
        return spec


sys.meta_path.insert(0, _Finder())


def _dump():
    ru = resource.getrusage(resource.RUSAGE_SELF)
    with open(os.path.join(_OUT, f"{os.getpid()}.json"), "w") as fh:
        json.dump({"argv": sys.orig_argv, "cpu_s": ru.ru_utime + ru.ru_stime, "calls": _T}, fh)


atexit.register(_dump)
'''


def _process_name(argv: list[str]) -> str:
    """world / coordinator / agent-1 / launch / router, from a child's original command line."""
    mod = argv[argv.index("-m") + 1] if "-m" in argv else Path(argv[1] if len(argv) > 1 else argv[0]).name
    mod = mod.removeprefix("hysense.")
    mod = {"agents": "agent", "runtime.router": "router", "rerun_cli": "rerun",
           "recorder": "recorder"}.get(mod, mod)
    if "--id" in argv:
        mod += "-" + argv[argv.index("--id") + 1]
    return mod


def breakdown(base: Path, seed: int, extra: list[str], timeout: float) -> dict[str, Any]:
    """Per-process CPU with and without recording, and the recording call sites' wall time."""
    probe = Path(tempfile.mkdtemp(prefix="hysense-probe-"))
    try:
        (probe / "sitecustomize.py").write_text(PROBE)
        out: dict[str, Any] = {}
        for record in (True, False):
            got = probe / ("rec" if record else "norec")
            got.mkdir()
            env = {"PYTHONPATH": f"{probe}{os.pathsep}{REPO}", "HS_PROBE_OUT": str(got)}
            r = one_run(base, seed, record, extra, timeout, env=env)
            cpu: dict[str, float] = {}
            calls: dict[str, dict[str, float]] = {}
            for f in sorted(got.glob("*.json")):
                d = json.loads(f.read_text())
                name = _process_name(d["argv"])
                cpu[name] = round(cpu.get(name, 0.0) + d["cpu_s"], 3)
                for key, (n, tot, mx) in d["calls"].items():
                    calls[f"{name} {key}"] = {"calls": n, "total_ms": round(tot * 1e3, 1),
                                              "mean_ms": round(tot * 1e3 / max(n, 1), 3), "max_ms": round(mx * 1e3, 1)}
            tag = "record" if record else "norecord"
            out[f"cpu_{tag}_s"] = cpu
            out[f"ticks_{tag}"] = r["result"].get("ticks")
            if record:
                out["calls"] = dict(sorted(calls.items(), key=lambda kv: -kv[1]["total_ms"]))
        return out
    finally:
        shutil.rmtree(probe, ignore_errors=True)


def one_run(out: Path, seed: int, record: bool, extra: list[str], timeout: float,
            env: dict[str, str] | None = None) -> dict[str, Any]:
    """One ``hysense run`` in a subprocess; its result.json plus the command's own wall time."""
    run_id = f"bench-rec-{'r' if record else 'n'}-{secrets.token_hex(4)}"
    d = out / run_id
    argv = [sys.executable, "-m", "hysense.launch", "run", SCENARIO, "--seed", str(seed), "--quiet",
            "--out", str(d), "--run-id", run_id, *extra] + ([] if record else ["--no-record"])
    env = {**os.environ, "PYTHONPATH": str(REPO), "CI": os.environ.get("CI", "true"), **(env or {})}
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    total = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    res_path = d / "result.json"
    if not res_path.exists():
        raise RuntimeError(f"hysense run wrote no result (exit {p.returncode}): {p.stderr[-2000:]}")
    result = json.loads(res_path.read_text())
    return {"dir": d, "total_s": total, "cpu_s": cpu, "exit": p.returncode, "result": result}


def per_process(run_dir: Path) -> dict[str, Any]:
    """Bytes and records of each process's capture file, the merged file's bytes and the recorder's
    own summary (records rendered, its wall time, how long it took after the fleet was down)."""
    from hysense.runtime.recording import SUFFIX, RecordReader

    out: dict[str, Any] = {}
    for f in sorted((run_dir / "rrd").glob(f"*{SUFFIX}")):
        r = RecordReader(f)
        n = len(r.read(final=True))
        out[f.stem] = {"bytes": f.stat().st_size, "records": n, **({"error": r.error} if r.error else {})}
    merged = run_dir / "run.rrd"
    if merged.exists():
        out["merged"] = {"bytes": merged.stat().st_size}
    res = run_dir / "result.json"
    if res.exists():
        out["recorder"] = json.loads(res.read_text()).get("recorder")
    return out


def run(json_out: bool = False, argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="python -m hysense.bench.bench_recording", description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pairs", type=int, default=2, help="recorded/unrecorded pairs (medians are reported)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    ap.add_argument("--robots", type=int, default=None)
    ap.add_argument("--natural", action="store_true",
                    help="run the scenario as it is (ends at the goal) instead of a fixed 40 s of sim time")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run, seconds")
    ap.add_argument("--keep", metavar="DIR", help="keep the run directories here (default: a temp dir, removed)")
    ap.add_argument("--breakdown", action="store_true",
                    help="also: per-process CPU and the time spent in each recording call site (two more runs)")
    a = ap.parse_args(argv or [])
    extra: list[str] = []
    fixed = [] if a.natural else ["world.time_limit=40", "coordinator.goal=12"]
    for s in [*fixed, *a.set]:
        extra += ["--set", s]
    if a.robots is not None:
        extra += ["--robots", str(a.robots)]
    base = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="hysense-bench-rec-"))
    base.mkdir(parents=True, exist_ok=True)
    runs: dict[bool, list[dict[str, Any]]] = {True: [], False: []}
    try:
        for i in range(max(1, a.pairs)):
            order = (True, False) if i % 2 == 0 else (False, True)
            for record in order:
                r = one_run(base, a.seed, record, extra, a.timeout)
                runs[record].append(r)
                if not json_out:
                    res = r["result"]
                    print(f"{'record   ' if record else 'no-record'}: total {r['total_s']:7.2f} s, mission "
                          f"{res['wall_time']:7.2f} s, cpu {r['cpu_s']:7.2f} s, sim {res['sim_time']:.1f} s "
                          f"({res['ticks']} ticks), exit {r['exit']}, "
                          f"{res['reason']}", file=sys.stderr)
        prof = per_process(runs[True][0]["dir"])
        detail = breakdown(base, a.seed, extra, a.timeout) if a.breakdown else None
    finally:
        if not a.keep:
            shutil.rmtree(base, ignore_errors=True)

    def med(record: bool, key: str) -> float:
        vals = {"total": lambda r: r["total_s"], "cpu": lambda r: r["cpu_s"],
                "mission": lambda r: float(r["result"]["wall_time"]),
                "per_tick": lambda r: 1000.0 * float(r["result"]["wall_time"]) / max(1, int(r["result"]["ticks"]))}
        return statistics.median(vals[key](r) for r in runs[record])

    rec_total, nor_total = med(True, "total"), med(False, "total")
    rec_mission, nor_mission = med(True, "mission"), med(False, "mission")
    rec_cpu, nor_cpu = med(True, "cpu"), med(False, "cpu")
    phases: dict[str, Any] = {}
    for key in ("startup_wall", "mission_wall"):
        for record in (True, False):
            vals = [float(r["result"][key]) for r in runs[record] if r["result"].get(key) is not None]
            if vals:
                phases[f"{key}_{'record' if record else 'norecord'}_s"] = round(statistics.median(vals), 3)
    hashes = {r["result"].get("trajectory_hash") for rs in runs.values() for r in rs}
    res0 = runs[True][0]["result"]
    out = {
        "scenario": "scenarios/paper.toml",
        "seed": a.seed,
        "overrides": [*fixed, *a.set],
        "robots": res0.get("robots"),
        "mode": res0.get("mode"),
        "pairs": len(runs[True]),
        "ticks": sorted({r["result"].get("ticks") for rs in runs.values() for r in rs}),
        "sim_time": res0.get("sim_time"),
        "completed": [r["result"].get("completed") for r in runs[True] + runs[False]],
        "total_record_s": round(rec_total, 3),
        "total_norecord_s": round(nor_total, 3),
        "mission_record_s": round(rec_mission, 3),
        "mission_norecord_s": round(nor_mission, 3),
        "overhead": round(rec_total / nor_total - 1.0, 4),
        "mission_overhead": round(rec_mission / nor_mission - 1.0, 4),
        "cpu_record_s": round(rec_cpu, 3),
        "cpu_norecord_s": round(nor_cpu, 3),
        "cpu_overhead": round(rec_cpu / nor_cpu - 1.0, 4),
        "ms_per_tick_record": round(med(True, "per_tick"), 3),
        "ms_per_tick_norecord": round(med(False, "per_tick"), 3),
        "totals_record_s": [round(r["total_s"], 3) for r in runs[True]],
        "totals_norecord_s": [round(r["total_s"], 3) for r in runs[False]],
        "phases": phases,
        "same_result": len(hashes) == 1 and None not in hashes,
        "per_process": prof,
        **({"breakdown": detail} if detail is not None else {}),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }
    if not json_out:
        print(f"recording overhead: {out['overhead']:+.1%} of the whole command "
              f"({rec_total:.2f} s vs {nor_total:.2f} s), {out['mission_overhead']:+.1%} of the mission, "
              f"{out['cpu_overhead']:+.1%} of the CPU time; "
              f"same result: {out['same_result']}", file=sys.stderr)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    res = run(json_out="--json" in argv, argv=argv)
    print(json.dumps(res, default=str) if "--json" in argv else json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

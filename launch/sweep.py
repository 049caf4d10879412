"""``hysense sweep``: the paper's Table I (and the baselines beyond it) on paired seeds.

Every condition runs on the same seeds, so on the same maps, start poses, true classes and noise
streams (the seed fixes them all). Each (condition, seed) is one ``hysense run`` in its
own subprocess, ``DIR/runs/{condition}/s{seed}/``; the sweep reads each ``result.json`` and writes

- ``DIR/runs.csv``      one row per run (``launch.stats.CSV_COLUMNS``),
- ``DIR/summary.json``  per-condition statistics, ratios and p-values against the baseline
                        (``--baseline``; by default ``info-flat``, the paper's row 3, where it is
                        swept),
- ``DIR/table.md``      the table beside the paper's,
- ``DIR/eta.png``       η per seed and condition, means with their 95 % intervals, the paper's η.

A run that exits 1 because the mission failed (the time limit passed) still has a result and counts
as a failure with its η. Exit 2 (bad input), a crash without a result, a result the world never
scored (no truth: a hung world stopped by the launcher's wall-clock limit) or a run in which a
process crashed with no fault injected is an error row: reported, left out of the statistics and run
again on resume. A (condition, seed) whose ``result.json`` exists, from the same command line, is not
run again unless ``--force``.

One run (start it, classify what it left, find it cached) is launch/sweep_run.py's; this module runs
the jobs and is the command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from hysense.launch import stats
from hysense.launch.conditions import (
    ALIASES,
    CONDITION_SETS,
    CONDITIONS,
    Job,
    build_jobs,
    condition_args,
    condition_overrides,
    parse_variant,
    resolve_conditions,
    with_policies,
)
from hysense.launch.snapshot import code_version, snapshot_code
from hysense.launch.stats import RunRow
from hysense.launch.sweep_outputs import write_outputs
from hysense.launch.sweep_run import cached_row, execute, interrupt_live_runs, launch_run
from hysense.runtime.policies import PolicyError

__all__ = ["ALIASES", "CONDITIONS", "CONDITION_SETS", "Job", "build_jobs", "condition_args", "resolve_conditions",
           "run_sweep", "write_outputs"]

# ------------------------------------------------------------------------------ the sweep


def run_sweep(
    jobs: Sequence[Job],
    runner: Callable[[Job], int] | None = None,
    parallel: int = 1,
    force: bool = False,
    progress: bool = True,
    on_row: Callable[[RunRow], None] | None = None,
) -> tuple[list[RunRow], dict[str, Any]]:
    """Run every job not already done (one at a time unless ``parallel`` > 1). Returns the rows (in
    job order) and counts. A KeyboardInterrupt stops launching, lets running jobs end (they get the
    signal too and score what they have), and returns what is done with ``interrupted`` set."""
    from tqdm import tqdm

    run = runner or launch_run
    rows: dict[int, RunRow] = {}
    todo: list[int] = []
    for i, j in enumerate(jobs):
        r = None if force else cached_row(j)
        if r is None:
            todo.append(i)
        else:
            rows[i] = r
    info: dict[str, Any] = {"cached": len(rows), "executed": 0, "interrupted": False}
    bar = tqdm(
        total=len(jobs),
        initial=len(rows),
        unit="run",
        disable=not progress,
        dynamic_ncols=True,
        desc="sweep",
        file=sys.stderr,
    )
    lock = threading.Lock()
    stop = threading.Event()

    def finish(i: int, r: RunRow) -> None:
        with lock:
            rows[i] = r
            info["executed"] += 1
            bad = sum(1 for x in rows.values() if not x.success)
            eta = "–" if not math.isfinite(r.eta) else f"{r.eta:.4f}"
            bar.set_postfix_str(f"{r.condition} s{r.seed}: {r.status} η={eta} | not ok so far: {bad}")
            bar.update(1)
            if on_row is not None:
                on_row(r)

    try:
        with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
            pending: dict[Future, int] = {}
            queue = list(todo)
            try:
                while queue or pending:
                    while queue and len(pending) < max(1, parallel) and not stop.is_set():
                        i = queue.pop(0)
                        pending[pool.submit(execute, jobs[i], run)] = i
                    if not pending:
                        break
                    done, _ = wait(list(pending), timeout=1.0, return_when=FIRST_COMPLETED)
                    for f in done:
                        finish(pending.pop(f), f.result())
            except KeyboardInterrupt:
                info["interrupted"] = True
                stop.set()
                interrupt_live_runs()
                for f, i in list(pending.items()):
                    try:
                        finish(i, f.result())
                    except KeyboardInterrupt:
                        pass
    finally:
        bar.close()
    return [rows[i] for i in sorted(rows)], info


# ------------------------------------------------------------------------------ the command


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="run conditions × seeds (the paper's Table I) and aggregate",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("--seeds", type=int, required=True, metavar="N", help="number of seeds per condition")
    p.add_argument("--first-seed", type=int, default=0, metavar="S", help="first seed (default 0)")
    p.add_argument(
        "--conditions",
        default="table1",
        help=f"table1 (the paper's rows), all, or a comma-separated list of {', '.join(CONDITIONS)} and of "
        "policies (each with every target and obstacle known; a plug-in's too: `hysense policies`)",
    )
    p.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=CONDITION:KEY=VALUE[:KEY=VALUE…]",
        help="a condition of this sweep's own: CONDITION with these scenario overrides, swept beside the others "
        "on the same seeds (repeatable), e.g. cap1=greedy-nearest:coordinator.max_reads=1",
    )
    p.add_argument(
        "--baseline",
        metavar="CONDITION",
        help=f"the condition ratios and p-values are taken against (default {stats.PAPER_ROW3}, the paper's "
        f"row 3, where it is swept; else {stats.BASELINE})",
    )
    p.add_argument("--robots", type=int, metavar="R", help="number of robots (default: the scenario's)")
    p.add_argument("-o", "--out", metavar="DIR", help="sweep directory (default runs/sweep-SCENARIO)")
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="J",
        help="runs at once (default 1: a run uses several processes already)",
    )
    p.add_argument("--force", action="store_true", help="run again even where a result exists")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override passed to every run (repeatable)",
    )
    p.add_argument(
        "--run-timeout", type=float, metavar="SEC", help="wall-clock limit per run (hysense run --timeout)"
    )
    p.add_argument(
        "--no-record", action="store_true", help="runs write no Rerun recordings (faster, smaller)"
    )
    p.add_argument(
        "--no-snapshot",
        action="store_true",
        help="run the working tree as it is at each run (default: every run executes a copy of the code and "
        "the scenario taken when the sweep starts, DIR/code)",
    )
    p.add_argument(
        "--engine",
        choices=("distributed", "local"),
        default="distributed",
        help="each run's engine (hysense run --engine): distributed (default) or local, every run one process",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def _run_code_versions(rows: Sequence[RunRow]) -> dict[str, int]:
    """How many runs executed each code version (from their sweep.json)."""
    out: dict[str, int] = {}
    for r in rows:
        try:
            v = json.loads((Path(r.run_dir) / "sweep.json").read_text()).get("code_version")
        except (OSError, ValueError, AttributeError):
            v = None
        out[str(v)] = out.get(str(v), 0) + 1
    return out


def default_baseline(conditions: Sequence[str]) -> str:
    """The faithful ablation, the paper's row 3 (``info-flat``), where it is swept; else stats.BASELINE."""
    return stats.PAPER_ROW3 if stats.PAPER_ROW3 in conditions else stats.BASELINE


def cmd_sweep(a: argparse.Namespace) -> int:
    from hysense.launch.cli import UsageError
    from hysense.runtime.scenario import load_scenario

    if a.seeds < 1:
        raise UsageError(f"--seeds: expected at least 1, got {a.seeds}")
    if a.jobs < 1:
        raise UsageError(f"--jobs: expected at least 1, got {a.jobs}")
    if a.robots is not None and a.robots < 1:
        raise UsageError(f"--robots: expected a positive number, got {a.robots}")
    if a.run_timeout is not None and a.run_timeout <= 0:
        raise UsageError(f"--run-timeout: expected a positive number of seconds, got {a.run_timeout}")
    # a policy's name is a condition too (built-in or plug-in): launch/conditions.py's policy_condition
    named = [*a.conditions.split(","), *(v.partition("=")[2].split(":")[0] for v in a.variant)]
    try:
        table = with_policies(named, dict(CONDITIONS))
    except PolicyError as exc:
        raise UsageError(f"--conditions: {exc}") from None
    for spec in a.variant:
        try:
            name, opts = parse_variant(spec, table)
        except ValueError as exc:
            raise UsageError(f"--variant: {exc}") from None
        table[name] = opts
    try:
        conditions = resolve_conditions(a.conditions, table)
    except ValueError as exc:
        raise UsageError(f"--conditions: {exc}") from None
    conditions += [n for n in table if n not in CONDITIONS and n not in conditions]  # every variant is swept
    baseline = ALIASES.get(a.baseline, a.baseline) if a.baseline else default_baseline(conditions)
    if baseline not in table:
        raise UsageError(f"--baseline: unknown condition {a.baseline!r}; expected one of {', '.join(table)}")
    if a.baseline and baseline not in conditions:
        raise UsageError(f"--baseline: {baseline} is not among the conditions swept ({', '.join(conditions)}); "
                         f"add it to --conditions")
    # refuse a bad scenario, override or condition before anything starts (ScenarioError → exit 2)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    scen = None
    for c in conditions:
        ov = condition_overrides(c, a.set, table)
        if a.robots is not None:
            ov.append(f"robots.count={a.robots}")
        scen = load_scenario(a.scenario, seed=seeds[0], overrides=ov)
    assert scen is not None
    out = Path(a.out) if a.out else Path("runs") / f"sweep-{Path(a.scenario).stem}"
    code_dir: Path | None = None
    code_id = code_version()
    scenario_arg = a.scenario
    if not a.no_snapshot:
        code_dir, digest, scen_copy = snapshot_code(out.resolve() / "code", a.scenario)
        code_id = f"{code_id or 'unknown'} snapshot {digest}"
        scenario_arg = str(scen_copy)
    jobs = build_jobs(
        scenario_arg,
        seeds,
        conditions,
        out,
        robots=a.robots,
        overrides=a.set,
        run_timeout=a.run_timeout,
        record=not a.no_record,
        code=code_dir,
        code_id=code_id,
        table=table,
    )
    if a.engine != "distributed":  # (the runs' arguments name it, so a resumed sweep reruns the other engine's)
        jobs = [dataclasses.replace(j, args=(*j.args, "--engine", a.engine)) for j in jobs]
    command = (
        " ".join(["hysense", "sweep", *sys.argv[2:]])
        if len(sys.argv) > 2 and sys.argv[1] == "sweep"
        else f"hysense sweep {a.scenario} --seeds {a.seeds}"
    )
    budget = scen.mission.stop == "budget"
    meta: dict[str, Any] = {
        "scenario": scen.name,
        # what the ratios and p-values are of: the score at the budget for a budget mission, else η (30)
        "metric": "score" if budget else "eta",
        "budget_distance": scen.mission.budget if budget else None,
        "budget_time": scen.mission.budget_time if budget else None,
        "scenario_file": a.scenario,
        "seeds": seeds,
        "conditions": conditions,
        "variants": {n: table[n] for n in conditions if n not in CONDITIONS},
        "baseline": baseline,
        "robots": scen.robots.count,
        "overrides": list(a.set),
        "command": command,
        "jobs": a.jobs,
        "engine": a.engine,
        "code_version": code_id,
        "title": f"{scen.name}: {len(seeds)} seeds × {len(conditions)} conditions, "
        f"{scen.robots.count} robots",
    }
    t0 = time.monotonic()
    rows, info = run_sweep(jobs, parallel=a.jobs, force=a.force, progress=not a.quiet)
    meta["run_code_versions"] = _run_code_versions(rows)
    meta.update(
        info,
        wall_time=round(time.monotonic() - t0, 1),
        run_wall_time_total=round(sum(r.wall_time for r in rows if math.isfinite(r.wall_time)), 1),
    )
    summary = write_outputs(out, rows, conditions, meta)
    print((out / "table.md").read_text())
    print(
        f"runs:    {out / 'runs.csv'} ({info['executed']} run now, {info['cached']} from earlier runs, "
        f"{meta['wall_time']:.0f} s wall)"
    )
    print(f"summary: {out / 'summary.json'}")
    print(f"plot:    {out / 'eta.png'}")
    if budget:
        print(f"score:   {out / 'score.png'}, curves {out / 'curve.png'} (metric: score; p Holm-corrected)")
    errors = summary.get("errors") or []
    if errors:
        print(
            f"hysense: {len(errors)} run(s) produced no result; see table.md and their sweep.log",
            file=sys.stderr,
        )
    if info["interrupted"]:
        print("hysense: sweep interrupted; run the same command again to resume", file=sys.stderr)
        return 1
    return 1 if errors else 0

"""``hysense sweep``: the paper's Table I (and the baselines beyond it) on paired seeds.

Every condition runs on the same seeds, so on the same maps, start poses, true classes and noise
streams (the seed fixes them all, DESIGN §3). Each (condition, seed) is one ``hysense run`` in its
own subprocess, ``DIR/runs/{condition}/s{seed}/``; the sweep reads each ``result.json`` and writes

- ``DIR/runs.csv``      one row per run (``launch.stats.CSV_COLUMNS``),
- ``DIR/summary.json``  per-condition statistics, ratios and p-values against ``random-known``,
- ``DIR/table.md``      the table beside the paper's,
- ``DIR/eta.png``       η per seed and condition, means with their 95 % intervals, the paper's η.

A run that exits 1 because the mission failed (the time limit passed) still has a result and counts
as a failure with its η. Exit 2 (bad input), a crash without a result, a result the world never
scored (no truth: a hung world stopped by the launcher's wall-clock limit) or a run in which a
process crashed with no fault injected is an error row: reported, left out of the statistics and run
again on resume. A (condition, seed) whose ``result.json`` exists, from the same command line, is not
run again unless ``--force``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from launch import stats
from launch.stats import CSV_COLUMNS, RunRow, row_from_result

REPO = Path(__file__).resolve().parent.parent

# name → the ``hysense run`` options that make it (launch/cli.py). Every option is explicit, so that a
# scenario's own defaults cannot leak into a condition.
CONDITIONS: dict[str, dict[str, str]] = {
    # the paper's Table I
    "info-known": {"policy": "info", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "info-unknown": {
        "policy": "info",
        "known-targets": "none",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # the paper's row 3 ("the expected information value was not considered"), two readings
    "info-flat": {"policy": "info-flat", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "explore-only": {
        "policy": "explore-only",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # a random target anywhere on the map: discards distance as well as information (not the paper's row 3)
    "random-assignment": {
        "policy": "random-assignment",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # beyond the paper (EVALUATION.md "Baselines to beat"), and the coordinator's better rule
    "lawnmower": {
        "policy": "lawnmower",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    "greedy-nearest": {
        "policy": "greedy-nearest",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    "info-hungarian": {
        "policy": "info",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "hungarian",
    },
    "info-gain": {"policy": "info-gain", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "info-voi": {"policy": "info-voi", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
}
ALIASES = {"random-known": "random-assignment"}  # old condition names → names
CONDITION_SETS: dict[str, tuple[str, ...]] = {
    "table1": ("info-known", "info-unknown", "info-flat", "explore-only", "random-assignment"),
    "all": tuple(CONDITIONS),
}
HARD_TIMEOUT = 3600.0  # s of wall time per run when --run-timeout is not given (hysense run has its own)
KILL_GRACE = 30.0  # s between SIGTERM and SIGKILL of a run that overstays


@dataclasses.dataclass(frozen=True)
class Job:
    condition: str
    seed: int
    run_dir: Path
    args: tuple[str, ...]  # the ``hysense run`` arguments (after ``run``), paths absolute
    timeout: float  # s of wall time before the sweep stops the run
    code: Path | None = None  # the code the run executes (a snapshot, see snapshot_code); None: this checkout
    code_id: str | None = None  # what that code is (git describe and content hash of the snapshot)


def resolve_conditions(spec: str) -> list[str]:
    """``table1``, ``all`` or a comma-separated list of condition names."""
    if spec in CONDITION_SETS:
        return list(CONDITION_SETS[spec])
    names = [ALIASES.get(s.strip(), s.strip()) for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in CONDITIONS]
    if bad or not names:
        raise ValueError(
            f"unknown condition {bad[0] if bad else spec!r}; expected table1, all or a comma-separated "
            f"list of {', '.join(CONDITIONS)}"
        )
    return list(dict.fromkeys(names))


def condition_args(name: str) -> list[str]:
    return [x for k, v in CONDITIONS[name].items() for x in (f"--{k}", v)]


def build_jobs(
    scenario: str,
    seeds: Sequence[int],
    conditions: Sequence[str],
    out: Path,
    robots: int | None = None,
    overrides: Sequence[str] = (),
    run_timeout: float | None = None,
    record: bool = True,
    code: Path | None = None,
    code_id: str | None = None,
) -> list[Job]:
    """Seed-major order, so that a sweep cut short still has paired seeds. Paths are made absolute
    (a run may execute in a code snapshot's directory)."""
    jobs = []
    scenario = str(Path(scenario).resolve())
    for seed in seeds:
        for c in conditions:
            run_dir = (out / "runs" / c / f"s{seed}").resolve()
            args = [scenario, "--seed", str(seed), "--quiet", "--out", str(run_dir), *condition_args(c)]
            if robots is not None:
                args += ["--robots", str(robots)]
            for o in overrides:
                args += ["--set", o]
            if run_timeout is not None:
                args += ["--timeout", str(run_timeout)]
            if not record:
                args += ["--no-record"]
            timeout = run_timeout + 120.0 if run_timeout is not None else HARD_TIMEOUT
            jobs.append(Job(c, seed, run_dir, tuple(args), timeout, code, code_id))
    return jobs


PACKAGES = ("runtime", "world", "agents", "coordinator", "launch", "bench")


def snapshot_code(dst: Path, scenario: str | Path | None = None) -> tuple[Path, str, Path | None]:
    """Copy the packages a run executes (and the scenario file) to ``dst``, so that every run of the
    sweep executes the same code even while the working tree changes (it does, on a shared machine:
    one 30-run sweep here executed 7 commits, and one run caught a half-edited file). Returns the
    directory, a content hash of what was copied, and the scenario's copy."""
    import hashlib

    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    for name in PACKAGES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, dst / name, ignore=ignore)
    scen_copy = None
    if scenario is not None:
        (dst / "scenarios").mkdir()
        scen_copy = dst / "scenarios" / Path(scenario).name
        shutil.copy2(scenario, scen_copy)
    h = hashlib.sha256()
    for f in sorted(p for p in dst.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(dst)).encode() + b"\0" + f.read_bytes())
    return dst, h.hexdigest()[:12], scen_copy


# ------------------------------------------------------------------------------ one run


_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()


def launch_run(job: Job, argv: Sequence[str] | None = None) -> int:
    """Run ``python -m launch run …`` (or ``argv``) for one job, its output in ``run_dir/sweep.log``;
    its exit status.

    A run that overstays ``job.timeout`` gets SIGTERM (the launcher then shuts its processes down),
    then SIGKILL after a grace period; the status is then −SIGTERM (or the signal that ended it).
    """
    job.run_dir.mkdir(parents=True, exist_ok=True)
    code = job.code or REPO  # ``python -m`` puts the working directory first on sys.path: run in the code's
    env = dict(os.environ, CI=os.environ.get("CI", "true"))
    env["PYTHONPATH"] = os.pathsep.join([str(code), *filter(None, [os.environ.get("PYTHONPATH")])])
    with open(job.run_dir / "sweep.log", "w") as log:
        proc = subprocess.Popen(
            list(argv) if argv is not None else [sys.executable, "-m", "launch", "run", *job.args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=str(code),
        )
        with _LIVE_LOCK:
            _LIVE.add(proc)
        try:
            return proc.wait(timeout=job.timeout)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=KILL_GRACE)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            return proc.returncode if proc.returncode < 0 else -int(signal.SIGTERM)
        finally:
            if proc.poll() is None:  # an exception while waiting: never leave a run behind
                proc.kill()
                proc.wait()
            with _LIVE_LOCK:
                _LIVE.discard(proc)


def interrupt_live_runs() -> None:
    """SIGINT to every run still going: each launcher then shuts its processes down and exits."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGINT)
            except OSError:
                pass


def _last_line(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def _read_result(run_dir: Path) -> dict[str, Any] | None:
    try:
        r = json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError):
        return None
    return r if isinstance(r, dict) else None


def _unscored(result: dict[str, Any]) -> str | None:
    """Why a result is not a measurement, or None if it is: the run was interrupted; the world never
    answered the truth query (no distance, no true classes: η was not measured, e.g. a hung world
    stopped by the launcher's wall-clock limit); or, with no fault injected, a process exited on its
    own (a crash, e.g. code that does not import: the robots never moved, η = 0 says nothing about
    the policy), or a lockstep barrier timed out (the run left the seed's deterministic trajectory)."""
    reason = str(result.get("reason", ""))
    if reason.startswith("interrupted"):
        return reason
    if "collisions" in result and result["collisions"] is None and not result.get("true_classes"):
        return f"not scored (the world gave no truth): {reason}"
    if not result.get("faults") and result.get("mode") == "lockstep" and (result.get("held_ticks") or 0) > 0:
        # a barrier waited past world.step_timeout (an overloaded machine) and the world went on with held
        # commands: a valid mission, but not the seed's deterministic one, so not paired with the others
        return f"{result['held_ticks']} tick(s) stepped on held commands after the step timeout; {reason}"
    if not result.get("faults"):  # no fault was injected, yet a process died: a crash, not an outcome
        crashes = [
            str(e.get("text"))
            for e in result.get("events") or []
            if isinstance(e, dict) and "exited with code" in str(e.get("text", ""))
        ]
        if crashes:
            more = f" (and {len(crashes) - 1} more)" if len(crashes) > 1 else ""
            return f"a process crashed: {crashes[0]}{more}; {reason}"
    return None


def row_for(job: Job, code: int) -> RunRow:
    """Classify a finished run: exit 0/1 with a scored result is a scored row (a failed mission still
    counts); anything else is an error row, with the reason or the last line of the run's output."""
    result = _read_result(job.run_dir) if code in (0, 1) else None
    why_not = _unscored(result) if result is not None else None
    if result is not None and why_not is None:
        return row_from_result(job.condition, job.seed, result, code, str(job.run_dir))
    if why_not is not None:
        why = why_not
    else:
        last = _last_line(job.run_dir / "sweep.log")
        if code in (0, 1):
            why = f"exit {code} without a result.json: {last}"
        elif code < 0:
            why = f"ended by signal {-code} (after the {job.timeout:.0f} s limit?): {last}"
        else:
            why = f"exit {code}: {last}"
    return RunRow(
        condition=job.condition,
        seed=job.seed,
        status="error",
        exit_code=code,
        reason=why,
        run_dir=str(job.run_dir),
    )


def cached_row(job: Job) -> RunRow | None:
    """The row of an earlier run of exactly this job (same arguments), if it finished with a result."""
    result = _read_result(job.run_dir)
    if result is None or _unscored(result) is not None:
        return None
    try:
        meta = json.loads((job.run_dir / "sweep.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or list(meta.get("args", [])) != list(job.args):
        return None
    if meta.get("exit_code") not in (0, 1):
        return None
    return row_from_result(job.condition, job.seed, result, int(meta["exit_code"]), str(job.run_dir))


def code_version() -> str | None:
    """``git describe --always --dirty`` of the repository the runs execute (None outside a checkout):
    the working tree can change during a long sweep, so every run records the code it ran."""
    try:
        r = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None


def execute(job: Job, runner: Callable[[Job], int]) -> RunRow:
    """Run one job from a clean directory and remember its arguments for resuming."""
    if job.run_dir.exists():
        shutil.rmtree(job.run_dir)  # stale recordings of an earlier run would be merged into this one
    job.run_dir.mkdir(parents=True)
    code = runner(job)
    row = row_for(job, code)
    meta = {"args": list(job.args), "exit_code": code, "code_version": job.code_id or code_version()}
    (job.run_dir / "sweep.json").write_text(json.dumps(meta))
    return row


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


def write_outputs(
    out: Path, rows: Sequence[RunRow], conditions: Sequence[str], meta: dict[str, Any]
) -> dict[str, Any]:
    """runs.csv, summary.json, table.md, eta.png; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    order = {c: k for k, c in enumerate(conditions)}
    rows = sorted(rows, key=lambda r: (order.get(r.condition, len(order)), r.seed))
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(
                {
                    k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in r.to_csv().items()
                }
            )
    baseline = meta.get("baseline") or stats.BASELINE
    summary = stats.json_safe(stats.summarize(rows, conditions=list(conditions), baseline=baseline))
    # the paper's figures stand beside ours only for its own set-up (scenarios/paper.toml)
    summary["paper"] = dict(stats.PAPER_TABLE1) if meta.get("scenario") == "paper" else {}
    summary["meta"] = stats.json_safe(meta)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    (out / "table.md").write_text(render_report_table(summary, meta))
    plot_eta(rows, summary, out / "eta.png", title=meta.get("title"))
    return summary


def render_report_table(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    seeds = meta.get("seeds") or []
    head = [
        f"# Sweep: {meta.get('scenario', '?')}, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per condition)"
        if seeds
        else "# Sweep",
        "",
        f"Command: `{meta.get('command', '')}`",
        "",
        "η = (W1 − W0) / D (30), D the group's total distance; ratio and p (paired two-sided Wilcoxon "
        f"signed-rank) against `{summary.get('baseline')}` on the same seeds; paper: Table I of Lu, Zhang, "
        "Ferrari; success = goal reached; collisions and wrong (classified with a wrong class) are totals.",
        "",
    ]
    errors = summary.get("errors") or []
    tail = []
    if errors:
        tail = ["", f"Error rows (no result, left out of the statistics): {len(errors)}", ""]
        tail += [f"- {e['condition']} seed {e['seed']}: exit {e['exit_code']}: {e['reason']}" for e in errors]
    table = stats.render_table(summary, summary.get("paper", stats.PAPER_TABLE1))
    return "\n".join(head) + "\n" + table + ("\n".join(tail) + "\n" if tail else "")


def plot_eta(rows: Sequence[RunRow], summary: dict[str, Any], path: Path, title: str | None = None) -> None:
    """Left: η of every run (filled: goal reached, hollow: failed), one grey line per seed across the
    conditions, each condition's mean with its 95 % bootstrap interval, and the paper's η. Right: the
    ratio of mean η over the baseline's with its paired 95 % interval, each seed's own ratio, and the
    paper's ratio (the comparable figure: absolute η depends on the sensor model and the map)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(summary["conditions"])
    base = summary.get("baseline", stats.BASELINE)
    paper = summary.get("paper", {}) or {}
    xs = {c: k for k, c in enumerate(names)}
    others = [c for c in names if c != base]
    two = bool(others) and base in names
    fig, axes = plt.subplots(
        1,
        2 if two else 1,
        figsize=(max(5.0, 1.5 * len(names) + 1.5) * (1.7 if two else 1), 4.2),
        dpi=110,
        squeeze=False,
        gridspec_kw={"width_ratios": [len(names), max(1, len(others))]} if two else None,
    )
    ax = axes[0, 0]
    by_seed: dict[int, dict[str, float]] = {}
    for r in rows:
        if r.scored and r.condition in xs and math.isfinite(r.eta):
            by_seed.setdefault(r.seed, {})[r.condition] = r.eta
    jitter = {
        sd: float(j)
        for sd, j in zip(sorted(by_seed), np.linspace(-0.1, 0.1, max(1, len(by_seed))), strict=False)
    }
    for sd, vals in by_seed.items():
        pts = sorted((xs[c] + jitter[sd], v) for c, v in vals.items())
        if len(pts) > 1:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.85", lw=0.8, zorder=1)
    for r in rows:
        if r.scored and r.condition in xs and math.isfinite(r.eta):
            ax.scatter(
                [xs[r.condition] + jitter.get(r.seed, 0.0)],
                [r.eta],
                s=22,
                zorder=3,
                facecolors="C0" if r.success else "none",
                edgecolors="C0",
            )
    for k, c in enumerate(names):
        s = summary["conditions"][c]
        m, ci = s.get("eta_mean"), s.get("eta_ci") or [None, None]
        if m is not None and ci[0] is not None:
            ax.errorbar(
                [xs[c] + 0.25],
                [m],
                yerr=[[max(0.0, m - ci[0])], [max(0.0, ci[1] - m)]],
                fmt="s",
                color="k",
                ms=5,
                capsize=4,
                zorder=4,
                label="mean, 95% CI" if k == 0 else None,
            )
        if paper.get(c) is not None:
            ax.scatter(
                [xs[c] + 0.38],
                [paper[c]],
                marker="D",
                color="C3",
                s=30,
                zorder=5,
                label="paper (Table I)" if c == next(n for n in names if paper.get(n) is not None) else None,
            )
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_xlim(-0.5, len(names) - 0.5)
    ax.set_ylabel("η = (W1 − W0) / D  (targets per m)")
    ax.set_ylim(bottom=0)
    ax.grid(axis="y", alpha=0.3)
    ax.scatter([], [], s=22, facecolors="C0", edgecolors="C0", label="run: goal reached")
    ax.scatter([], [], s=22, facecolors="none", edgecolors="C0", label="run: failed")
    ax.legend(fontsize=7, loc="best")
    if two:
        ax2 = axes[0, 1]
        ax2.axhline(1.0, color="0.5", lw=0.8, ls="--")
        base_eta = by_seed_cond(rows, base)
        for k, c in enumerate(others):
            mine = by_seed_cond(rows, c)
            per = [mine[sd] / base_eta[sd] for sd in sorted(set(mine) & set(base_eta)) if base_eta[sd] > 0]
            ax2.scatter(
                k + np.linspace(-0.1, 0.1, max(1, len(per)))[: len(per)],
                per,
                s=14,
                color="C0",
                alpha=0.6,
                zorder=3,
                label="one seed" if k == 0 else None,
            )
            r = summary.get("ratios", {}).get(c)
            rci = (summary.get("ratio_ci") or {}).get(c) or [None, None]
            if r is not None and rci[0] is not None:
                ax2.errorbar(
                    [k + 0.25],
                    [r],
                    yerr=[[max(0.0, r - rci[0])], [max(0.0, rci[1] - r)]],  # a point may lie outside
                    fmt="s",
                    color="k",
                    ms=5,
                    capsize=4,
                    zorder=4,
                    label="ratio of means, 95% CI" if k == 0 else None,
                )
            if paper.get(c) is not None and paper.get(base):
                ax2.scatter(
                    [k + 0.38],
                    [paper[c] / paper[base]],
                    marker="D",
                    color="C3",
                    s=30,
                    zorder=5,
                    label="paper" if c == next(n for n in others if paper.get(n) is not None) else None,
                )
        ax2.set_xticks(range(len(others)), others, fontsize=8)
        ax2.set_xlim(-0.5, len(others) - 0.5)
        ax2.set_ylabel(f"η / η({base}) on the same seeds")
        ax2.set_ylim(bottom=0)
        ax2.grid(axis="y", alpha=0.3)
        ax2.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def by_seed_cond(rows: Sequence[RunRow], condition: str) -> dict[int, float]:
    return {r.seed: r.eta for r in rows if r.condition == condition and r.scored and math.isfinite(r.eta)}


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
        help=f"table1 (the paper's rows), all, or a comma-separated list of {', '.join(CONDITIONS)}",
    )
    p.add_argument(
        "--baseline",
        metavar="CONDITION",
        help=f"the condition ratios and p-values are taken against (default {stats.BASELINE}, where swept)",
    )
    p.add_argument("--robots", type=int, metavar="R", help="number of robots (default: the scenario's)")
    p.add_argument("--out", metavar="DIR", help="sweep directory (default runs/sweep-SCENARIO)")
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


def cmd_sweep(a: argparse.Namespace) -> int:
    from launch.cli import UsageError
    from runtime.scenario import load_scenario

    if a.seeds < 1:
        raise UsageError(f"--seeds: expected at least 1, got {a.seeds}")
    if a.jobs < 1:
        raise UsageError(f"--jobs: expected at least 1, got {a.jobs}")
    if a.robots is not None and a.robots < 1:
        raise UsageError(f"--robots: expected a positive number, got {a.robots}")
    if a.run_timeout is not None and a.run_timeout <= 0:
        raise UsageError(f"--run-timeout: expected a positive number of seconds, got {a.run_timeout}")
    try:
        conditions = resolve_conditions(a.conditions)
    except ValueError as exc:
        raise UsageError(f"--conditions: {exc}") from None
    baseline = ALIASES.get(a.baseline, a.baseline) if a.baseline else stats.BASELINE
    if baseline not in CONDITIONS:
        raise UsageError(f"--baseline: unknown condition {a.baseline!r}; expected one of {', '.join(CONDITIONS)}")
    if a.baseline and baseline not in conditions:
        raise UsageError(f"--baseline: {baseline} is not among the conditions swept ({', '.join(conditions)}); "
                         f"add it to --conditions")
    # refuse a bad scenario, override or condition before anything starts (ScenarioError → exit 2)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    scen = None
    for c in conditions:
        o = CONDITIONS[c]
        ov = [
            *a.set,
            f'mission.policy="{o["policy"]}"',
            f'prior.targets="{o["known-targets"]}"',
            f'prior.obstacles="{o["known-obstacles"]}"',
            f'coordinator.assignment="{o["assignment"]}"',
        ]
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
    )
    command = (
        " ".join(["hysense", "sweep", *sys.argv[2:]])
        if len(sys.argv) > 2 and sys.argv[1] == "sweep"
        else f"hysense sweep {a.scenario} --seeds {a.seeds}"
    )
    meta: dict[str, Any] = {
        "scenario": scen.name,
        "scenario_file": a.scenario,
        "seeds": seeds,
        "conditions": conditions,
        "baseline": baseline,
        "robots": scen.robots.count,
        "overrides": list(a.set),
        "command": command,
        "jobs": a.jobs,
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

"""One run of a sweep: ``launch_run`` starts one ``hysense run`` for a (condition, seed) job in its own
subprocess (bounded by the job's timeout, never left behind), ``row_for`` classifies what it left
(a scored row, a failed mission with its η, or an error row with the reason), ``cached_row`` finds
an earlier run of the same job for resuming, and ``execute`` does one job from a clean directory.

What counts as an error row, and why, is launch/sweep.py's docstring; running many jobs and the
command are launch/sweep.py's.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hysense.launch.conditions import Job
from hysense.launch.snapshot import code_version
from hysense.launch.stats import RunRow, row_from_result

REPO = Path(__file__).resolve().parent.parent

KILL_GRACE = 30.0  # s between SIGTERM and SIGKILL of a run that overstays


# ------------------------------------------------------------------------------ one run


_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()


def launch_run(job: Job, argv: Sequence[str] | None = None) -> int:
    """Run ``python -m hysense.launch run …`` (or ``argv``) for one job, its output in ``run_dir/sweep.log``;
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
            list(argv) if argv is not None else [sys.executable, "-m", "hysense.launch", "run", *job.args],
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

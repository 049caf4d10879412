"""Helpers for tests that run whole missions with ``hysense run`` in a subprocess.

Every run gets a unique run id and its own directory; the launcher runs in its own session so a
failing test can end its whole process tree; after each run the test checks that none of the PIDs
the launcher reported is still alive.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hysense.launch.supervisor import pid_alive  # noqa: F401  (re-exported for the tests)

REPO = Path(__file__).resolve().parent.parent
PAPER = str(REPO / "scenarios" / "paper.toml")


def unique_run_id(tag: str) -> str:
    return f"t-{tag}-{secrets.token_hex(4)}"


def processes_of_run(run_id: str) -> list[int]:
    """PIDs of any process whose command line names ``run_id`` (our children all get --run RUN)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if run_id.encode() in cmd and int(d.name) != os.getpid():
            out.append(int(d.name))
    return [p for p in out if pid_alive(p)]


class Run:
    def __init__(self, code: int, out: Path, stdout: str, stderr: str, run_id: str):
        self.code = code
        self.out = out
        self.stdout = stdout
        self.stderr = stderr
        self.run_id = run_id
        path = out / "result.json"
        self.result: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}

    def __repr__(self) -> str:
        return f"Run(code={self.code}, reason={self.result.get('reason')!r}, stderr={self.stderr[-2000:]!r})"

    def all_pids(self) -> list[int]:
        pids = []
        for p in self.result.get("processes", []):
            pids.extend(p.get("pids") or [p["pid"]])
        return pids


def start(args: list[str], tmp: Path, tag: str, run_id: str | None = None) -> tuple[subprocess.Popen, Path, str]:
    run_id = run_id or unique_run_id(tag)
    out = tmp / run_id
    argv = [sys.executable, "-m", "hysense.launch", "run", *args, "--out", str(out), "--run-id", run_id, "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(REPO), CI=os.environ.get("CI", "true"))
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    return proc, out, run_id


def finish(proc: subprocess.Popen, out: Path, run_id: str, timeout: float) -> Run:
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_tree(proc, run_id)
        stdout, stderr = proc.communicate(timeout=30)
        raise AssertionError(f"hysense run did not finish in {timeout} s; stderr: {stderr[-3000:]}") from None
    finally:
        if proc.poll() is None:
            kill_tree(proc, run_id)
    return Run(proc.returncode, out, stdout, stderr, run_id)


def kill_tree(proc: subprocess.Popen, run_id: str) -> None:
    """End the launcher's session and every process of the run, whatever state they are in."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    for pid in processes_of_run(run_id):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def run(args: list[str], tmp: Path, tag: str, timeout: float = 300.0) -> Run:
    proc, out, run_id = start(args, tmp, tag)
    r = finish(proc, out, run_id, timeout)
    assert_no_orphans(r)
    return r


def assert_no_orphans(r: Run, wait: float = 5.0) -> None:
    """No PID the launcher started, and no process naming the run id, is left running."""
    end = time.monotonic() + wait
    while True:
        left = [p for p in r.all_pids() if pid_alive(p)] + processes_of_run(r.run_id)
        if not left or time.monotonic() > end:
            break
        time.sleep(0.1)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not left, f"processes left running after the run: {left}"

"""Start, watch, restart and reap the processes of a run.

Every child is a separate OS process (``python -m hysense.world …``) in its own process group, with its
stderr and stdout in ``DIR/logs/{name}.log``, and with the kernel's parent-death signal set so that
it gets SIGTERM even if the launcher itself is SIGKILLed (the children also exit on their own when
the launcher's liveliness token disappears). ``Supervisor.shutdown`` ends everything, escalating
from a polite request to SIGTERM to SIGKILL, and reaps every child: nothing is left running.
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger("hysense.supervisor")

_PR_SET_PDEATHSIG = 1


def child_setup() -> None:  # runs in the child between fork and exec
    """Own process group (a terminal's Ctrl-C reaches the launcher only) and SIGTERM when the
    launcher dies."""
    os.setpgrp()
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass


@dataclasses.dataclass
class RestartPolicy:
    """``never`` or ``on-failure`` (restart after ``delay`` s, at most ``cap`` times)."""

    mode: str = "never"
    delay: float = 0.5
    cap: int = 3

    @classmethod
    def parse(cls, text: str) -> RestartPolicy:
        """``never`` or ``on-failure[,delay=S][,cap=N]``: S a finite number of seconds in [0, 3600], N a
        whole number in [0, 1000]; ValueError naming the policy and the option otherwise."""
        from hysense.runtime.faults import number

        form = "never or on-failure[,delay=S][,cap=N]"
        mode, _, rest = text.partition(",")
        if mode not in ("never", "on-failure"):
            raise ValueError(f"restart policy {text!r}: expected {form}")
        pol = cls(mode)
        for part in rest.split(",") if rest else ():
            k, eq, v = part.partition("=")
            try:
                if not eq:
                    raise ValueError(f"option {part!r} has no value")
                if k == "delay":
                    pol.delay = number(v, "delay", 0.0, 3600.0)
                elif k == "cap":
                    if not v.strip().isdigit() or int(v) > 1000:
                        raise ValueError(f"cap {v!r} is not a whole number in [0, 1000]")
                    pol.cap = int(v)
                else:
                    raise ValueError(f"unknown option {k!r}")
            except ValueError as exc:
                raise ValueError(f"restart policy {text!r}: {exc}; expected {form}") from None
        return pol


def child_name(role: str, node_id: str) -> str:
    """``world``, ``coordinator``, ``router`` (one of each), else ``{role}-{id}`` (``agent-2``)."""
    return role if role in ("world", "coordinator", "router") else f"{role}-{node_id}"


@dataclasses.dataclass
class Child:
    role: str
    node_id: str
    argv_for: Callable[[int], list[str]]  # incarnation -> argv
    policy: RestartPolicy
    log_path: Path
    proc: subprocess.Popen | None = None
    pid: int = 0
    incarnation: int = 0
    restarts: int = 0
    exit_code: int | None = None
    max_rss_mb: float = 0.0
    cpu_s: float = 0.0  # user + system CPU time of every incarnation so far (from wait4's rusage)
    pids: list[int] = dataclasses.field(default_factory=list)
    history: list[dict] = dataclasses.field(default_factory=list)
    expected_exit: bool = False
    restart_at: float | None = None
    gone: bool = False  # exited and will not come back

    @property
    def name(self) -> str:
        return child_name(self.role, self.node_id)

    def record(self) -> dict:
        return {"role": self.role, "id": self.node_id, "pid": self.pid, "pids": list(self.pids),
                "incarnation": self.incarnation, "exit_code": self.exit_code, "restarts": self.restarts,
                "max_rss_mb": round(self.max_rss_mb, 1), "cpu_s": round(self.cpu_s, 3)}


class Supervisor:
    """Owns the children of one run. Thread-safe; ``poll()`` is called from the launcher's loop."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None):
        self.log_dir = log_dir
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self._lock = threading.RLock()
        self.events: list[dict] = []  # exits and restarts, for result.json and the event log
        self.on_event: Callable[[dict], None] | None = None
        self._closing = False

    def add(self, role: str, node_id: str, argv_for: Callable[[int], list[str]], policy: RestartPolicy) -> Child:
        c = Child(role, node_id, argv_for, policy, self.log_dir / f"{child_name(role, node_id)}.log")
        with self._lock:
            self.children.append(c)
        return c

    def start(self, c: Child) -> None:
        with self._lock:
            c.incarnation += 1
            argv = c.argv_for(c.incarnation)
            mode = "ab" if c.incarnation > 1 else "wb"
            with open(c.log_path, mode) as fh:
                if c.incarnation > 1:
                    fh.write(f"\n---- restart: incarnation {c.incarnation} ----\n".encode())
                    fh.flush()
                c.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                          env=self.env, preexec_fn=child_setup, close_fds=True)
            c.pid = c.proc.pid
            c.pids.append(c.pid)
            c.exit_code = None
            c.gone = False
            c.restart_at = None
            c.expected_exit = False
            log.debug("started %s pid %d incarnation %d: %s", c.name, c.pid, c.incarnation, " ".join(argv))

    def _reap(self, c: Child, block: bool) -> bool:
        """Collect c's exit status (and its peak memory). True if it has exited."""
        if c.proc is None or c.proc.returncode is not None:
            return True
        try:
            pid, status, rusage = os.wait4(c.pid, 0 if block else os.WNOHANG)
        except ChildProcessError:
            c.proc.returncode = c.proc.returncode if c.proc.returncode is not None else -1
            return True
        if pid == 0:
            return False
        c.proc.returncode = os.waitstatus_to_exitcode(status)
        c.exit_code = c.proc.returncode
        c.max_rss_mb = max(c.max_rss_mb, rusage.ru_maxrss / 1024.0)
        c.cpu_s += rusage.ru_utime + rusage.ru_stime
        return True

    def poll(self) -> list[Child]:
        """Reap exited children and restart those whose policy says so. Returns children that exited now."""
        exited = []
        now = time.monotonic()
        with self._lock:
            for c in self.children:
                if c.proc is not None and c.exit_code is None and not c.gone and self._reap(c, block=False):
                    c.exit_code = c.proc.returncode
                    exited.append(c)
                    ev = {"what": "exit", "process": c.name, "pid": c.pid, "incarnation": c.incarnation,
                          "exit_code": c.exit_code, "wall": time.time(), "expected": c.expected_exit}
                    self._event(ev)
                    failed = c.exit_code != 0 and not c.expected_exit
                    if (failed and not self._closing and c.policy.mode == "on-failure"
                            and c.restarts < c.policy.cap):
                        c.restart_at = now + c.policy.delay
                    else:
                        c.gone = True
                if c.restart_at is not None and now >= c.restart_at and not self._closing:
                    c.restarts += 1
                    self.start(c)
                    self._event({"what": "restart", "process": c.name, "pid": c.pid,
                                 "incarnation": c.incarnation, "wall": time.time()})
        return exited

    def _event(self, ev: dict) -> None:
        self.events.append(ev)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:  # an observer must not break supervision
                log.exception("event observer failed")

    def signal(self, c: Child, sig: int) -> bool:
        """Send ``sig`` to c's process (not its group). False if it is not running."""
        with self._lock:
            if c.proc is None or c.exit_code is not None or c.proc.returncode is not None:
                return False
            try:
                os.kill(c.pid, sig)
                return True
            except ProcessLookupError:
                return False

    def shutdown(self, grace: float = 5.0, order: list[str] | None = None) -> None:
        """Wait up to ``grace`` s for children to leave on their own (the caller has asked them to),
        then SIGTERM, then SIGKILL; reap all. ``order`` lists roles to end last (e.g. the router)."""
        self._closing = True
        last = set(order or [])
        first = [c for c in self.children if c.role not in last]
        final = [c for c in self.children if c.role in last]
        for c in self.children:
            c.expected_exit = True
            if c.role == "rogue":  # a fault's rogue publisher is no node either
                self.signal(c, signal.SIGTERM)
        self._end(first, grace)
        for c in final:  # the router is no node: it does not listen for Control; ask it at once
            self.signal(c, signal.SIGTERM)
        self._end(final, grace)

    def _end(self, group: list[Child], grace: float) -> None:
        deadline = time.monotonic() + grace
        pending = [c for c in group if not self._reap(c, block=False)]
        while pending and time.monotonic() < deadline:
            time.sleep(0.02)
            pending = [c for c in pending if not self._reap(c, block=False)]
        for sig, wait in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
            if not pending:
                break
            for c in pending:
                log.warning("%s (pid %d) still running: sending %s", c.name, c.pid, signal.Signals(sig).name)
                try:
                    os.killpg(c.pid, sig)
                except (ProcessLookupError, PermissionError):
                    try:
                        os.kill(c.pid, sig)
                    except ProcessLookupError:
                        pass
            end = time.monotonic() + wait
            while pending and time.monotonic() < end:
                time.sleep(0.02)
                pending = [c for c in pending if not self._reap(c, block=False)]
        for c in group:
            self._reap(c, block=True)
            if c.exit_code is None and c.proc is not None:
                c.exit_code = c.proc.returncode
            c.gone = True
        # the group of each child may hold grandchildren (none of ours spawn any); end them too
        for c in group:
            try:
                os.killpg(c.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def python_module_argv(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def pid_alive(pid: int) -> bool:
    """True if ``pid`` runs (a zombie does not count)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return False

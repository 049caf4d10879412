"""Shared test helpers: free loopback ports, unique run ids, a Zenoh router, child processes reaped.

Use from any test module::

    from tests.helpers import Children, free_endpoint, router, run_id, wait_until

    def test_something():
        with router() as ep, Children() as kids:
            p = kids.spawn(["-m", "hysense.world", "--run", run_id(), "--connect", ep, "--no-record"])
            ...

Every process started through :class:`Children` is killed (its whole process group) and reaped when
the block ends, whatever happens in between. Waits are bounded (``wait_until`` returns False on
timeout, for the test to assert): no test here measures speed.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from hysense.launch.run import free_port  # a port on 127.0.0.1 that was free a moment ago

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def run_id(prefix: str = "t") -> str:
    """A run id no other test (or engineer) uses: keys of concurrent tests never mix."""
    return f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:10]}"


def wait_until(predicate: Callable[[], Any], timeout: float = 5.0, interval: float = 0.01) -> bool:
    """Poll ``predicate`` until it is truthy (True) or ``timeout`` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)


@contextlib.contextmanager
def router(endpoint: str | None = None) -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port; yields its endpoint; closed afterwards."""
    from hysense.runtime.zconfig import start_router

    ep = endpoint or free_endpoint()
    last: Exception | None = None
    for _ in range(5):  # a port taken between free_port() and bind: try another
        try:
            session = start_router(ep)
            break
        except Exception as exc:  # zenoh.ZError
            last = exc
            ep = free_endpoint()
    else:
        raise RuntimeError(f"could not start a router: {last}")
    try:
        yield ep
    finally:
        session.close()


def child_env(**extra: str) -> dict[str, str]:
    """The environment for a child Python: the repo on PYTHONPATH, rerun analytics off."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["CI"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Children:
    """Start child processes (each in its own process group); kill and reap them all on exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []
        self._logs: dict[int, Path] = {}
        self._tmp = tempfile.TemporaryDirectory(prefix="hysense-test-")

    def spawn(self, args: Sequence[str], python: bool = True, **kw: Any) -> subprocess.Popen[bytes]:
        """``args`` after the interpreter (``["-m", "hysense.world", ...]``) unless ``python=False``."""
        cmd = [PYTHON, *args] if python else list(args)
        kw.setdefault("cwd", str(REPO))
        kw.setdefault("env", child_env())
        kw.setdefault("stdout", subprocess.PIPE)
        log_path = Path(self._tmp.name) / f"child-{len(self.procs)}.log"
        with open(log_path, "wb") as err:  # a file, not a pipe: a chatty child never blocks on it
            kw.setdefault("stderr", err)
            p = subprocess.Popen(cmd, start_new_session=True, **kw)
        self.procs.append(p)
        self._logs[p.pid] = log_path
        return p

    def stderr(self, p: subprocess.Popen[bytes]) -> str:
        """What child ``p`` wrote to stderr so far (for assertions and failure messages)."""
        path = self._logs.get(p.pid)
        return path.read_text(errors="replace") if path is not None and path.exists() else ""

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc: object) -> None:
        self.reap_all()

    def reap_all(self, timeout: float = 5.0) -> None:
        for p in self.procs:
            kill(p, timeout)
        self.procs.clear()
        self._tmp.cleanup()


def kill(p: subprocess.Popen[bytes], timeout: float = 5.0) -> int | None:
    """SIGKILL ``p``'s process group if still running, then reap it (and close its pipes)."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)
    try:
        p.wait(timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            p.kill()
        p.wait(timeout)
    for f in (p.stdout, p.stderr, p.stdin):
        if f is not None:
            with contextlib.suppress(Exception):
                f.close()
    return p.returncode


def stop(p: subprocess.Popen[bytes], sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
    """Send ``sig`` and wait up to ``timeout`` for a clean exit; returns the exit code (None if hung)."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def rerun_exe() -> str:
    """The ``rerun`` command of this interpreter's environment (or the one on PATH)."""
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def serve_grpc(kids: Children, port: int, saved: Path) -> subprocess.Popen[bytes]:
    """A headless Rerun gRPC server on loopback that saves what it receives to ``saved`` (the viewer
    cannot run here: no GPU); returns once it listens."""
    srv = kids.spawn([rerun_exe(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                      "--save", str(saved)], python=False, env=dict(os.environ, CI="true"))

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, timeout=20, interval=0.05), kids.stderr(srv)
    return srv


def forbid_processes(monkeypatch: Any) -> list[object]:
    """Make every ``subprocess.Popen`` (the one way the launcher starts a child) fail, and return the
    list of the argument tuples it was called with: a refused input must leave it empty."""
    started: list[object] = []

    class NoPopen:
        def __init__(self, *args: object, **kw: object) -> None:
            started.append(args)
            raise AssertionError(f"a process was started: {args}")

    monkeypatch.setattr(subprocess, "Popen", NoPopen)
    return started

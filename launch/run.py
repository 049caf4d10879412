"""``hysense run``: one command, one mission, one result, one recording.

Starts a router, the world, the coordinator and N agents as separate OS processes, waits for
``Done``, asks the world for the truth, scores, shuts everything down, lets the recorder finish
``DIR/run.rrd`` (``python -m hysense.recorder``, which renders the processes' capture files during the run) and
writes ``DIR/result.json``. Nothing is left running, whatever happens (Ctrl-C, SIGTERM to the
launcher, a crash of any child).

The options of a run and ``run_mission`` (one run from start to result) are here; the launcher's
side of the run itself, which starts and follows the processes, is launch/mission.py's ``Mission``.
"""

from __future__ import annotations

import dataclasses
import logging
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hysense.launch.result import build_result, exit_status, write_result
from hysense.launch.supervisor import Child
from hysense.runtime import sched
from hysense.runtime.scenario import Scenario

if TYPE_CHECKING:
    from hysense.launch.mission import Mission

log = logging.getLogger("hysense.run")

DEFAULT_RESTART = {"router": "on-failure", "world": "never", "coordinator": "on-failure", "agent": "never"}


@dataclasses.dataclass
class RunOptions:
    scenario: Scenario
    out: Path
    run_id: str
    realtime: float = 0.0
    timeout: float | None = None
    log_level: str = "warning"
    mode: str = "client"  # zenoh topology: every process a client of the router, or peers meshing
    zenoh_config: str | None = None
    faults: list[str] = dataclasses.field(default_factory=list)
    restart: dict[str, str] = dataclasses.field(default_factory=dict)
    record: bool = True
    progress: bool = True
    viewer_url: str | None = None
    spawn_viewer: bool = False
    secure: bool = False
    listen_host: str = "127.0.0.1"
    router_listen: str | None = None  # where our router listens (default: a free loopback port)
    connect: str | None = None  # join an existing router here instead of starting one
    sched: str = "auto"  # CPU scheduling policy of every process (runtime/sched.py)
    ros2: bool = False  # start the ROS 2 bridge (bridge/launch.py)
    ros_domain: int = 0
    ros2_agent: int | None = None  # this robot's agent is the bridge, driven from ROS 2 (implies ros2)
    ros2_rate: float = 20.0  # Hz of wall time of the bridge's per-tick topics (0: every tick)

    @property
    def sched_policy(self) -> str:
        """``batch`` or ``inherit``, passed to every process as ``--sched``."""
        return sched.resolve(self.sched, self.realtime <= 0)


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_port(host: str, port: int, timeout: float, proc: Child | None = None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc is not None and proc.proc is not None and proc.proc.poll() is not None:
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


def new_run_id(name: str, seed: int) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in name)[:24]
    return f"{safe}-s{seed}-{secrets.token_hex(3)}"


def rerun_exe() -> str | None:
    """The ``rerun`` command installed with this interpreter's rerun-sdk (else the one on PATH)."""
    return shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def run_mission(opts: RunOptions, mission: Callable[[RunOptions], Mission] | None = None) -> tuple[int, dict[str, Any]]:
    """Run one mission to its end (``mission``: a Mission subclass, e.g. one host's share of a fleet).
    Returns (exit status, result)."""
    from hysense.launch.mission import Mission

    m = (mission or Mission)(opts)
    prev: dict[signal.Signals, Any] = {}

    def on_signal(signum: int, frame: Any) -> None:
        m.stop_reason = f"interrupted by {signal.Signals(signum).name}"

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            prev[sig] = signal.signal(sig, on_signal)
    got: dict[str, Any] = {"truth": None, "coord": None, "logs": {}}
    rrd = None
    try:
        if opts.faults:
            from hysense.launch.faults import FaultPlan

            m.fault_plan = FaultPlan.from_specs(opts.faults, opts.scenario)
        m.start()
        m.wait()
        if m.bus is not None and not m.stop_reason:
            got = m.collect()
            m.record_score(got)
    except Exception as exc:
        m.fail_reason = m.fail_reason or f"launcher error: {type(exc).__name__}: {exc}"
        log.exception("launcher error")
    finally:
        m.shutdown()
        for sig, h in prev.items():
            signal.signal(sig, h)
    wall = time.monotonic() - m.t_wall0
    if opts.record:
        rrd = m.out / "run.rrd"
        if not rrd.exists():
            rrd = None
            log.warning("no recording: the recorder wrote no run.rrd (see %s)", m.out / "logs" / "recorder.log")
    result = build_result(m, got, wall, rrd)
    write_result(m.out / "result.json", result)
    if opts.progress:
        m.final_progress(result)
    return exit_status(result), result

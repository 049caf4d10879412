"""``hysense run --viewer``: spawn the Rerun viewer bound to loopback and stream the run to it."""

from __future__ import annotations

import os
import signal
import subprocess
import time

from launch.run import free_port, rerun_exe, wait_port


def spawn_viewer(host: str = "127.0.0.1") -> tuple[subprocess.Popen, str]:
    """Start ``rerun --bind 127.0.0.1 --port P`` and return (process, gRPC URL to connect to)."""
    exe = rerun_exe()
    if exe is None:
        raise RuntimeError("the rerun command is not installed")
    port = free_port(host)
    proc = subprocess.Popen([exe, "--bind", host, "--port", str(port)], stdin=subprocess.DEVNULL,
                            start_new_session=True)
    ok = wait_port(host, port, 20.0)
    time.sleep(1.0)  # a viewer without a display opens its port, then dies: look again
    if not ok or proc.poll() is not None:
        _end(proc)
        raise RuntimeError(f"the Rerun viewer did not stay up on port {port} (it needs a display and a GPU); "
                           "use --connect-viewer URL with a viewer running elsewhere, or open run.rrd afterwards")
    return proc, f"rerun+http://{host}:{port}/proxy"


def _end(proc: subprocess.Popen) -> None:
    """End the viewer's whole session (the ``rerun`` wrapper and the viewer binary it starts)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

"""``hysense run --viewer`` and ``--web-viewer``: a Rerun viewer bound to loopback that the run streams to
(the desktop viewer, or the web viewer served by ``python -m hysense.recorder.view --live``)."""

from __future__ import annotations

import os
import signal
import subprocess
import time

from hysense.launch.run import free_port, rerun_exe, wait_port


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


def spawn_web_viewer(bind: str = "127.0.0.1", timeout: float = 90.0) -> tuple[subprocess.Popen, str]:
    """Start ``python -m hysense.recorder.view --live --bind ADDR`` (Rerun's web viewer and the gRPC proxy the
    run's recorder streams into; the recorder owns rerun) and return (process, gRPC URL). Its first
    line on standard output is ``{"grpc": URL, "url": URL}``; it prints the URL and the ssh line to reach
    it on standard error, which the user sees."""
    import json
    import select
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "hysense.recorder.view", "--live", "--bind", bind],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else b""
    try:
        grpc = json.loads(line)["grpc"]
    except (ValueError, KeyError, TypeError):
        _end(proc)
        raise RuntimeError("the web viewer did not start (see the line above)") from None
    return proc, grpc


def keep_serving(proc: subprocess.Popen) -> None:
    """After the run: the web viewer serves the whole run until Ctrl-C, then ends."""
    import sys

    print("the web viewer keeps serving the run; Ctrl-C stops it", file=sys.stderr)
    try:
        proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        _end(proc)

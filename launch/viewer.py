"""``hysense run --viewer``: spawn the Rerun viewer bound to loopback and stream the run to it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

from launch.run import free_port, wait_port


def spawn_viewer(host: str = "127.0.0.1") -> tuple[subprocess.Popen, str]:
    """Start ``rerun --bind 127.0.0.1 --port P`` and return (process, gRPC URL to connect to)."""
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        raise RuntimeError("the rerun command is not installed")
    port = free_port(host)
    proc = subprocess.Popen([exe, "--bind", host, "--port", str(port)], stdin=subprocess.DEVNULL,
                            start_new_session=True)
    if not wait_port(host, port, 20.0):
        proc.terminate()
        raise RuntimeError(f"the Rerun viewer did not open port {port} (does this machine have a GPU?)")
    time.sleep(0.2)
    return proc, f"rerun+http://{host}:{port}/proxy"

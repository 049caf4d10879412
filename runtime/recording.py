"""Recording set-up: one capture stream per process, all rendered into one recording (DESIGN §9).

Every process opens :func:`open_recording`, which gives a :class:`runtime.capture.CaptureStream`
writing ``out_dir/rrd/{role}-{id}-{incarnation}.hsrec``: the process's Rerun calls, as data, with
no rerun imported (that import costs each process about 0.45 s of CPU). Code that logs takes its
archetypes from the stream (``rr = rec.rr``; ``rec.log(path, rr.Points2D(...))``,
``rec.send_columns(...)``, ``set_time(rec, k, t)``), exactly as it would with
``rr.RecordingStream``. The recorder (``launch/recorder.py``: the launcher starts it, or ``hysense
render DIR`` afterwards) renders every capture file of a run into one recording, application id
``hysense`` and recording id = run id, with the timelines ``tick`` and ``sim_time``, and logs each
file's process as the static entity ``processes/{role}/{id}/{incarnation}``.

A process started by hand (no launcher to render for it) renders its own file at close, into
``out_dir/rrd/{role}-{id}-{incarnation}.rrd``, which ``rerun rrd merge`` joins with the files of the
fleet's other processes, wherever they ran. With ``connect_viewer`` (a gRPC URL such as
``rerun+http://127.0.0.1:9876/proxy``) such a process starts a recorder that follows its file and
streams it live to the viewer.

A disabled recording is a :class:`NullRecording`: it accepts the same calls and does nothing (test
``if rec:`` to skip building what would be logged).
"""

from __future__ import annotations

import logging
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from runtime.capture import RR, SUFFIX, CaptureStream

log = logging.getLogger("hysense.recording")

APP_ID = "hysense"
TICK = "tick"
SIM_TIME = "sim_time"


class NullRecording:
    """A cheap stand-in for a disabled recording stream: every method is a no-op; falsy."""

    path: Path | None = None
    rr = RR

    def __bool__(self) -> bool:
        return False

    def is_enabled(self) -> bool:
        return False

    def _noop(self, *args: Any, **kwargs: Any) -> None:
        return None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return self._noop


def capture_path(out_dir: str | Path, role: str, node_id: int | str, incarnation: int) -> Path:
    return Path(out_dir) / "rrd" / f"{role}-{node_id}-{incarnation}{SUFFIX}"


def rrd_path(out_dir: str | Path, role: str, node_id: int | str, incarnation: int) -> Path:
    """Where a process started by hand renders its own recording at close."""
    return Path(out_dir) / "rrd" / f"{role}-{node_id}-{incarnation}.rrd"


def open_recording(run_id: str, role: str, node_id: int | str, incarnation: int,
                   out_dir: str | Path | None, enabled: bool = True,
                   connect_viewer: str | None = None, render_at_close: bool = False) -> Any:
    """A :class:`CaptureStream` to ``out_dir/rrd/{role}-{id}-{inc}.hsrec``, or a
    :class:`NullRecording` when disabled or with nowhere to write. ``render_at_close``: render the
    file into ``…/{role}-{id}-{inc}.rrd`` at :func:`close_recording` (a process started by hand);
    ``connect_viewer``: stream it live to that viewer through a following recorder."""
    if not enabled or (out_dir is None and not connect_viewer):
        return NullRecording()
    base = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hysense-rec-"))
    rec = CaptureStream(capture_path(base, role, node_id, incarnation), run_id, role, node_id, incarnation)
    dst = rrd_path(base, role, node_id, incarnation)
    rec.render_to = dst if render_at_close else None
    if connect_viewer:
        cmd = [sys.executable, "-m", "launch.recorder", str(base), "--run-id", run_id, "--files", str(rec.path),
               "--follow", "--viewer", connect_viewer, "-o", str(dst)]
        try:
            rec.follower = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
            rec.render_to = None  # the follower writes it
        except OSError as exc:
            log.warning("no live viewer stream: %s", exc)
    log.debug("recording %s to %s%s", run_id, rec.path, f" and {connect_viewer}" if connect_viewer else "")
    return rec


def process_entity(role: str, node_id: int | str, incarnation: int) -> str:
    return f"processes/{role}/{node_id}/{incarnation}"


def set_time(rec: Any, k: int, t: float) -> None:
    """Set the timelines ``tick`` (sequence k) and ``sim_time`` (duration t seconds) on ``rec``."""
    if not rec:
        return
    rec.set_time(TICK, sequence=int(k))
    rec.set_time(SIM_TIME, duration=float(t))


def close_recording(rec: Any, timeout: float = 60.0) -> None:
    """Close ``rec``; render it if it was opened so (see :func:`open_recording`). Safe on a
    NullRecording and twice."""
    if not isinstance(rec, CaptureStream):
        return
    rec.disconnect()  # (a stream whose writes failed is closed already: its follower still gets its end)
    follower = rec.follower
    if follower is not None:
        rec.follower = None
        try:
            if follower.stdin:
                follower.stdin.close()
            follower.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            follower.kill()
            follower.wait()
        return
    dst = rec.render_to
    if dst is not None:
        rec.render_to = None
        try:
            from launch.recorder import render_files

            render_files([rec.path], dst, rec.run_id)
        except Exception as exc:
            log.warning("recording not rendered: %s", exc)

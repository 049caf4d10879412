"""Rerun set-up: one explicit recording stream per process, all in one recording (DESIGN §9).

Every process opens ``rr.RecordingStream("hysense", recording_id=RUN)`` (same application id and
recording id, so ``rerun rrd merge`` joins them into one recording) and writes its own file
``out_dir/rrd/{role}-{id}-{incarnation}.rrd``. With ``connect_viewer`` (a gRPC URL such as
``rerun+http://127.0.0.1:9876/proxy``) the same stream is also sent live to a viewer (rerun 0.41
supports several sinks at once: ``set_sinks(FileSink, GrpcSink)``). A viewer URL nobody answers costs
about 5 s at start (rerun waits for the connection) and again at close; the file is written anyway.

Use the stream's methods (``rec.log(...)``, ``rec.send_columns(...)``, ``set_time(rec, k, t)``),
never the global ``rr.log``. A disabled recording is a :class:`NullRecording`: it accepts the same
calls and does nothing (test ``if rec:`` to skip building expensive archetypes).

Every stream announces its process on opening (:func:`announce_process`): a static entity
``processes/{role}/{id}/{incarnation}`` with ``role, id, incarnation, pid, host`` (``rr.AnyValues``),
so that a merged recording tells which processes logged to it (``hysense inspect``).
"""

from __future__ import annotations

import logging
import os
import socket
from pathlib import Path
from typing import Any

log = logging.getLogger("hysense.recording")

APP_ID = "hysense"
TICK = "tick"
SIM_TIME = "sim_time"


class NullRecording:
    """A cheap stand-in for a disabled ``rr.RecordingStream``: every method is a no-op; falsy."""

    path: Path | None = None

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


def rrd_path(out_dir: str | Path, role: str, node_id: int | str, incarnation: int) -> Path:
    return Path(out_dir) / "rrd" / f"{role}-{node_id}-{incarnation}.rrd"


def open_recording(run_id: str, role: str, node_id: int | str, incarnation: int,
                   out_dir: str | Path | None, enabled: bool = True,
                   connect_viewer: str | None = None) -> Any:
    """An ``rr.RecordingStream`` saving to ``out_dir/rrd/{role}-{id}-{inc}.rrd`` (and streaming to
    ``connect_viewer`` if given), or a :class:`NullRecording` when disabled or with nowhere to write."""
    if not enabled or (out_dir is None and not connect_viewer):
        return NullRecording()
    import rerun as rr  # imported here: a process without a recording does not pay for rerun

    rec = rr.RecordingStream(APP_ID, recording_id=run_id)
    sinks: list[Any] = []
    path: Path | None = None
    if out_dir is not None:
        path = rrd_path(out_dir, role, node_id, incarnation)
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if connect_viewer:
        sinks.append(rr.GrpcSink(connect_viewer))
    rec.set_sinks(*sinks)
    rec.path = path  # type: ignore[attr-defined]  # where the file goes (None: viewer only)
    announce_process(rec, role, node_id, incarnation, os.getpid())
    log.debug("recording %s to %s%s", run_id, path, f" and {connect_viewer}" if connect_viewer else "")
    return rec


def process_entity(role: str, node_id: int | str, incarnation: int) -> str:
    return f"processes/{role}/{node_id}/{incarnation}"


def announce_process(rec: Any, role: str, node_id: int | str, incarnation: int, pid: int) -> None:
    """Log the static entity ``processes/{role}/{id}/{incarnation}`` (role, id, incarnation, pid,
    host) so that the merged recording tells who logged to it. Each incarnation gets its own entity:
    a restarted process does not hide its predecessor. No-op on a NullRecording."""
    if not rec:
        return
    import rerun as rr

    rec.log(process_entity(role, node_id, incarnation),
            rr.AnyValues(role=str(role), id=str(node_id), incarnation=int(incarnation), pid=int(pid),
                         host=socket.gethostname()), static=True)


def set_time(rec: Any, k: int, t: float) -> None:
    """Set the timelines ``tick`` (sequence k) and ``sim_time`` (duration t seconds) on ``rec``."""
    if not rec:
        return
    rec.set_time(TICK, sequence=int(k))
    rec.set_time(SIM_TIME, duration=float(t))


def close_recording(rec: Any, timeout: float = 5.0) -> None:
    """Flush and close ``rec`` (the file gets its footer). Safe on a NullRecording and twice."""
    if not rec:
        return
    try:
        rec.flush(timeout_sec=timeout)
    except Exception as exc:
        log.warning("recording flush failed: %s", exc)
    try:
        rec.disconnect()
    except Exception as exc:
        log.warning("recording close failed: %s", exc)

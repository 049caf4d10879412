"""Recording: each process writes its records to a capture file; the recorder renders them.

Every process opens :func:`open_recording`, which gives a :class:`RecordStream` writing
``out_dir/rrd/{role}-{id}-{incarnation}.hsrec``: the process's records (``runtime/records.py``),
encoded by the bus's codec. Nothing here imports rerun (that import costs a process about 0.45 s of
CPU, and a run has six processes that record). The recorder (``python -m hysense.recorder``: the launcher
starts it, or ``hysense render DIR`` afterwards) renders every capture file of a run into one
recording, application id ``hysense`` and recording id = run id, with the timelines ``tick`` and
``sim_time``.

File format (little-endian): the magic ``b"HSREC1\\n"``, then records, each a ``uint32`` length
``n`` and ``n`` bytes: one byte ``m``, the record type's name in ``m`` ASCII bytes, and the
record's encoding (:meth:`runtime.messages.Message.encode`). The first record is a
:class:`runtime.records.Header` (run, role, id, incarnation, pid, host). A batch of records is
written with one ``os.write`` (the callers batch: a capture file gets a few hundred writes per run),
so a process killed mid-run leaves every record written but perhaps a cut last one, which the
reader drops and counts (``truncated``, ``truncated_bytes``). A record that does not decode is counted
and named by the reader, and reading goes on with the next one. A frame whose length cannot be right
is damage, not a cut tail: the reader skips to the next whole frame and counts the bytes it skipped
(``corrupt``, ``corrupt_bytes``); damage in the very last frame, with nothing whole after it and bytes
that could begin a record, cannot be told from a cut and counts as one.

A process started by hand (no launcher to render for it) renders its own file at close, into
``out_dir/rrd/{role}-{id}-{incarnation}.rrd`` (a ``python -m hysense.recorder`` subprocess), which
``rerun rrd merge`` or ``hysense render`` joins with the files of the fleet's other processes,
wherever they ran. With ``connect_viewer`` (a gRPC URL such as
``rerun+http://127.0.0.1:9876/proxy``) such a process starts a recorder that follows its file and
streams it live to the viewer.

A disabled recording is a :class:`NullRecording`: it accepts the same calls and does nothing (test
``if rec:`` to skip building what would be recorded).
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from hysense.runtime.messages import Message, MessageError
from hysense.runtime.records import BY_NAME, Header

log = logging.getLogger("hysense.recording")

APP_ID = "hysense"
TICK = "tick"
SIM_TIME = "sim_time"
MAGIC = b"HSREC1\n"
SUFFIX = ".hsrec"
MAX_RECORD = 256 << 20
_LEN = struct.Struct("<I")


class RecordError(ValueError):
    """A capture file that cannot be read."""


def frame(rec: Message) -> bytes:
    """One record's bytes in a capture file: length, type name, encoding."""
    name = type(rec).__name__.encode("ascii")
    body = rec.encode()
    return _LEN.pack(1 + len(name) + len(body)) + bytes((len(name),)) + name + body


class NullRecording:
    """A cheap stand-in for a disabled recording stream: every method is a no-op; falsy."""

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


class RecordStream:
    """Appends records to the capture file ``path`` (see the module docstring). Truthy while open.
    A failed write is logged once and recording stops (the node goes on)."""

    def __init__(self, path: str | Path, run_id: str, role: str, node_id: int | str, incarnation: int):
        self.path = Path(path)
        self.run_id = str(run_id)
        self.render_to: Path | None = None  # where close_recording renders the file
        self.follower: Any = None  # a recorder process following the file (subprocess.Popen), if any
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self.records = 0
        self.bytes = 0
        self.header = Header(str(run_id), str(role), str(node_id), int(incarnation), os.getpid(), socket.gethostname())
        self._write(MAGIC + frame(self.header))

    def __bool__(self) -> bool:
        return self._fd is not None

    def is_enabled(self) -> bool:
        return self._fd is not None

    def _write(self, data: bytes) -> None:
        if self._fd is None:
            return
        try:
            os.write(self._fd, data)
            self.bytes += len(data)
        except OSError as exc:
            log.warning("recording to %s failed, recording stops: %s", self.path, exc)
            self.disconnect()

    def write(self, *records: Message) -> None:
        """Append ``records`` with one write."""
        self.write_all(records)

    def write_all(self, records: Iterable[Message]) -> None:
        if self._fd is None:
            return
        frames = [frame(r) for r in records]
        if frames:
            self._write(b"".join(frames))
            self.records += len(frames)

    def disconnect(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


class RecordReader:
    """Reads a capture file as it grows: :meth:`read` returns the records completed since the last
    call (the header is kept in ``header``). A cut last record is kept for the next call;
    ``final=True`` drops it and counts it in ``truncated`` (and its bytes in ``truncated_bytes``). A
    record that does not decode, or of an unknown type, is counted in ``bad`` (by type and reason)
    and skipped. A frame whose length cannot be right (0, over :data:`MAX_RECORD`, or, at the end,
    past the end of a file that has whole records after it, or before bytes that cannot begin a
    record) is damage, not a cut tail: reading resynchronises on the next frame that decodes whole,
    and the bytes skipped are counted in ``corrupt`` (stretches) and ``corrupt_bytes``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f: Any = None
        self._buf = b""
        self._magic = False
        self.header: Header | None = None
        self.records = 0
        self.truncated = 0
        self.truncated_bytes = 0
        self.corrupt = 0
        self.corrupt_bytes = 0
        self.bad: Counter[str] = Counter()
        self.error: str | None = None

    def _decode(self, data: bytes) -> Message | None:
        m = data[0] if data else 0
        name = data[1:1 + m].decode("ascii", "replace")
        cls = BY_NAME.get(name)
        if cls is None or len(data) < 1 + m:
            self._refuse(name or "?", "unknown record type")
            return None
        try:
            return cls.decode(data[1 + m:], key=name)
        except MessageError as exc:
            self._refuse(name, str(exc))
            return None

    def _refuse(self, name: str, reason: str) -> None:
        key = f"{name}: {reason[:120]}"
        if not self.bad:
            log.warning("%s: record refused: %s", self.path.name, key)
        self.bad[key] += 1

    @staticmethod
    def _frame_at(buf: bytes, q: int) -> int | None:
        """The end of a whole frame at ``q`` that decodes (a known type, a valid record), or None."""
        if len(buf) - q < _LEN.size + 2:
            return None
        (n,) = _LEN.unpack_from(buf, q)
        end = q + _LEN.size + n
        if not 0 < n <= MAX_RECORD or end > len(buf):
            return None
        data = buf[q + _LEN.size:end]
        m = data[0]
        cls = BY_NAME.get(data[1:1 + m].decode("ascii", "replace")) if 0 < m < len(data) else None
        if cls is None:
            return None
        try:
            cls.decode(data[1 + m:], key=cls.__name__)
        except MessageError:
            return None
        return end

    def _resync(self, buf: bytes, pos: int) -> int | None:
        """The start of the first whole frame after ``pos`` (see ``_frame_at``), or None."""
        for q in range(pos + 1, len(buf) - _LEN.size - 1):
            if self._frame_at(buf, q) is not None:
                return q
        return None

    @staticmethod
    def _could_begin_a_record(rest: bytes) -> bool:
        """Could ``rest`` (what follows a frame's length, to the end of the file) be the start of a
        record cut short: a name length, then (a prefix of) a known type's name?"""
        if not rest:
            return True
        m = rest[0]
        got = rest[1:1 + m].decode("ascii", "replace")
        return 0 < m <= 64 and any(name.startswith(got) and len(name) == m for name in BY_NAME)

    def _skip(self, pos: int, to: int) -> None:
        if not self.corrupt:
            log.warning("%s: %d corrupt byte(s) at offset %d skipped", self.path.name, to - pos, pos)
        self.corrupt += 1
        self.corrupt_bytes += to - pos

    def read(self, final: bool = False) -> list[Message]:
        if self.error is not None:
            return []
        if self._f is None:
            try:
                self._f = open(self.path, "rb")  # noqa: SIM115 (kept open while the file grows)
            except OSError as exc:
                self.error = f"cannot open: {exc}"
                return []
        chunk = self._f.read()
        if chunk:
            self._buf += chunk
        out: list[Message] = []
        buf, pos = self._buf, 0
        if not self._magic:
            if len(buf) < len(MAGIC):
                if final and buf:
                    self.error = "not a capture file"
                return out
            if buf[:len(MAGIC)] != MAGIC:
                self.error = "not a capture file"
                return out
            self._magic, pos = True, len(MAGIC)
        while len(buf) - pos >= _LEN.size:
            (n,) = _LEN.unpack_from(buf, pos)
            whole = 0 < n <= MAX_RECORD and len(buf) - pos - _LEN.size >= n
            if not whole:
                broken = not 0 < n <= MAX_RECORD
                if not broken and not final:
                    break  # the rest of the record is still being written (or cut: decided at the end)
                q = self._resync(buf, pos)
                if q is not None:
                    self._skip(pos, q)
                    pos = q
                    continue
                if not broken and self._could_begin_a_record(buf[pos + _LEN.size:]):
                    break  # a cut tail: dropped below (final)
                if not final:
                    break  # a frame may yet follow (the file grows): decide then
                self._skip(pos, len(buf))
                pos = len(buf)
                break
            data = buf[pos + _LEN.size:pos + _LEN.size + n]
            pos += _LEN.size + n
            rec = self._decode(data)
            if rec is None:
                continue
            if self.header is None:
                if not isinstance(rec, Header):
                    self.error = "no header"
                    break
                self.header = rec
            else:
                out.append(rec)
                self.records += 1
        self._buf = buf[pos:]
        if self.header is None and self.error is None and self._magic and (final or self.bad):
            self.error = "no header"
        if final:
            if self._buf and self.error is None:
                self.truncated += 1
                self.truncated_bytes += len(self._buf)
            self._buf = b""
            self.close()
        return out

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def iter_records(path: str | Path) -> Iterator[Message]:
    """Every complete record of a capture file (header excluded); raises RecordError on a broken file."""
    r = RecordReader(path)
    yield from r.read(final=True)
    if r.error:
        raise RecordError(f"{path}: {r.error}")


def capture_path(out_dir: str | Path, role: str, node_id: int | str, incarnation: int) -> Path:
    return Path(out_dir) / "rrd" / f"{role}-{node_id}-{incarnation}{SUFFIX}"


def rrd_path(out_dir: str | Path, role: str, node_id: int | str, incarnation: int) -> Path:
    """Where a process started by hand renders its own recording at close."""
    return Path(out_dir) / "rrd" / f"{role}-{node_id}-{incarnation}.rrd"


def recorder_argv(*args: str) -> list[str]:
    """The command of the recorder process (``python -m hysense.recorder``), started like any process."""
    return [sys.executable, "-m", "hysense.recorder", *args]


def open_recording(run_id: str, role: str, node_id: int | str, incarnation: int,
                   out_dir: str | Path | None, enabled: bool = True,
                   connect_viewer: str | None = None, render_at_close: bool = False) -> Any:
    """A :class:`RecordStream` to ``out_dir/rrd/{role}-{id}-{inc}.hsrec``, or a
    :class:`NullRecording` when disabled or with nowhere to write. ``render_at_close``: render the
    file into ``…/{role}-{id}-{inc}.rrd`` at :func:`close_recording` (a process started by hand);
    ``connect_viewer``: stream it live to that viewer through a following recorder."""
    if not enabled or (out_dir is None and not connect_viewer):
        return NullRecording()
    base = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hysense-rec-"))
    rec = RecordStream(capture_path(base, role, node_id, incarnation), run_id, role, node_id, incarnation)
    dst = rrd_path(base, role, node_id, incarnation)
    rec.render_to = dst if render_at_close else None
    if connect_viewer:
        cmd = recorder_argv(str(base), "--run-id", run_id, "--files", str(rec.path), "--follow",
                            "--viewer", connect_viewer, "-o", str(dst))
        try:
            rec.follower = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
            rec.render_to = None  # the follower writes it
        except OSError as exc:
            log.warning("no live viewer stream: %s", exc)
    log.debug("recording %s to %s%s", run_id, rec.path, f" and {connect_viewer}" if connect_viewer else "")
    return rec


def process_entity(role: str, node_id: int | str, incarnation: int) -> str:
    return f"processes/{role}/{node_id}/{incarnation}"


def close_recording(rec: Any, timeout: float = 60.0) -> None:
    """Close ``rec``; render it if it was opened so (see :func:`open_recording`). Safe on a
    NullRecording and twice."""
    if not isinstance(rec, RecordStream):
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
        cmd = recorder_argv(str(rec.path.parent.parent), "--run-id", rec.run_id, "--files", str(rec.path),
                            "-o", str(dst))
        try:
            r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
            if r.returncode != 0:
                log.warning("recording not rendered (exit %s): %s", r.returncode, r.stderr.strip()[-300:])
        except (OSError, subprocess.TimeoutExpired) as exc:
            log.warning("recording not rendered: %s", exc)

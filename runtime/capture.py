"""Recording by capture: a node writes its Rerun calls to a file; one recorder renders them (DESIGN §9).

Importing rerun costs a process about 0.45 s of CPU (``python -X importtime -c "import rerun"``),
and a lockstep run has six processes that log. So a node does not import rerun: its recording
stream is a :class:`CaptureStream`, which takes the same calls as ``rr.RecordingStream`` (``log``,
``send_columns``, ``set_time``, ``flush``, ``disconnect``) and appends each one, as data, to its own
*capture file* ``DIR/rrd/{role}-{id}-{incarnation}.hsrec``. The archetypes it is given are built
with :data:`RR`, a stand-in for the ``rerun`` module whose every attribute and call yields an
:class:`Expr`: ``RR.Points2D.columns(positions=xy).partition(n)`` is a description of that
expression, not a value. The recorder (``launch/recorder.py``) reads the files as they grow, and
:func:`evaluate` turns each expression into the real rerun object and logs it, so that the
recording is what the node would have logged itself.

File format (little-endian): the magic ``b"HSCAP1\\n"``, then records, each a ``uint32`` length and
that many bytes of msgpack. The first record is the header map ``{run, role, id, incarnation, pid,
host}``; every later one is a list:

- ``["log", path, times, expr, static]``: ``rec.log(path, expr, static=static)`` at ``times``;
- ``["cols", path, indexes, columns]``: ``rec.send_columns(path, indexes=…, columns=…)``; a list of
  column lists in ``columns`` is flattened;

``times`` is a list of ``[timeline, kind, value]`` with kind ``"sequence"``, ``"duration"`` or
``"timestamp"``: the time set on the stream when the call was made. Inside a record, msgpack ext type
1 is a numpy array (``[dtype.str, shape, bytes]``) and ext type 2 an expression node: ``["g", name]``
(a name of rerun's, or ``"hs:NAME"`` for a helper of :data:`HELPERS`), ``["a", node, attr]`` or
``["c", node, args, kwargs]``.

A record is written with one ``os.write`` as soon as it is made (the callers batch: a capture file
gets a few hundred records per run), so a process killed mid-run leaves every record but perhaps a
cut last one, which the reader drops. Evaluation only reaches rerun's archetypes and a few of its
classes and methods (:data:`TOP_NAMES`, :data:`ATTRS`): a capture file cannot make the recorder do
anything else.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

log = logging.getLogger("hysense.capture")

MAGIC = b"HSCAP1\n"
SUFFIX = ".hsrec"
EXT_ARRAY = 1
EXT_EXPR = 2
_LEN = struct.Struct("<I")
MAX_RECORD = 256 << 20

# rerun names an expression may start from (besides the archetypes of rerun.archetypes)
TOP_NAMES = frozenset({"TimeColumn", "ComponentColumn", "AnyValues", "Clear"})
# attributes an expression may take (methods of archetypes and column lists)
ATTRS = frozenset({"columns", "partition", "from_fields", "descriptor_values"})


class CaptureError(ValueError):
    """A capture file or record that cannot be read or evaluated."""


# ---------------------------------------------------------------------------- expressions


class Expr:
    """A rerun expression not yet evaluated: a node ``("g", name)``, ``("a", expr, attr)`` or
    ``("c", expr, args, kwargs)``. Attributes and calls make bigger expressions."""

    __slots__ = ("node",)

    def __init__(self, node: tuple[Any, ...]):
        self.node = node

    def __getattr__(self, name: str) -> Expr:
        if name.startswith("_"):
            raise AttributeError(name)
        return Expr(("a", self, name))

    def __call__(self, *args: Any, **kwargs: Any) -> Expr:
        return Expr(("c", self, list(args), kwargs))

    def __repr__(self) -> str:
        n = self.node
        if n[0] == "g":
            return f"rr.{n[1]}" if not n[1].startswith("hs:") else n[1]
        if n[0] == "a":
            return f"{n[1]!r}.{n[2]}"
        return f"{n[1]!r}(…)"


class _RR:
    """Stands for the ``rerun`` module in capturing code: ``RR.X`` is ``Expr(("g", "X"))``;
    ``RR.hs("NAME")`` is a helper of :data:`HELPERS`, evaluated by the recorder."""

    def __getattr__(self, name: str) -> Expr:
        if name.startswith("_"):
            raise AttributeError(name)
        return Expr(("g", name))

    @staticmethod
    def hs(name: str) -> Expr:
        return Expr(("g", f"hs:{name}"))


RR = _RR()


def _default(obj: Any) -> Any:
    if isinstance(obj, Expr):
        return msgpack.ExtType(EXT_EXPR, msgpack.packb(list(obj.node), default=_default, use_bin_type=True))
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf" and obj.dtype.byteorder in "=<|":
            a = np.ascontiguousarray(obj)
            return msgpack.ExtType(EXT_ARRAY, msgpack.packb([a.dtype.str, list(a.shape), a.tobytes()],
                                                            use_bin_type=True))
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple | set | frozenset):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot capture a {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code == EXT_ARRAY:
        dtype, shape, buf = msgpack.unpackb(data, raw=False)
        dt = np.dtype(dtype)
        if dt.kind not in "biuf":
            raise CaptureError(f"array of dtype {dtype!r}")
        return np.frombuffer(buf, dtype=dt).reshape(shape)
    if code == EXT_EXPR:
        node = msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=False)
        if not isinstance(node, list) or not node or node[0] not in ("g", "a", "c"):
            raise CaptureError("bad expression node")
        return Expr(tuple(node))
    raise CaptureError(f"unknown ext type {code}")


def pack(obj: Any) -> bytes:
    """One record's bytes (msgpack with numpy arrays and expressions as ext types)."""
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=False)
    except CaptureError:
        raise
    except Exception as exc:
        raise CaptureError(f"bad record: {type(exc).__name__}: {exc}") from None


def evaluate(value: Any, rr: Any, helpers: dict[str, Callable[..., Any]] | None = None) -> Any:
    """The real value of a captured value: expressions evaluated against the ``rerun`` module ``rr``
    (only :data:`TOP_NAMES`, the archetypes, :data:`ATTRS` and ``helpers``), lists and dicts item by item."""
    if isinstance(value, Expr):
        n = value.node
        if n[0] == "g":
            name = n[1]
            if not isinstance(name, str):
                raise CaptureError("bad name")
            if name.startswith("hs:"):
                fn = (HELPERS if helpers is None else helpers).get(name[3:])
                if fn is None:
                    raise CaptureError(f"unknown helper {name!r}")
                return fn
            if name in TOP_NAMES or (not name.startswith("_") and hasattr(rr.archetypes, name)):
                return getattr(rr, name)
            raise CaptureError(f"rerun name {name!r} is not allowed")
        if n[0] == "a":
            if len(n) != 3 or n[2] not in ATTRS:
                raise CaptureError(f"attribute {n[2:]!r} is not allowed")
            return getattr(evaluate(n[1], rr, helpers), n[2])
        if len(n) != 4 or not isinstance(n[2], list) or not isinstance(n[3], dict):
            raise CaptureError("bad call node")
        fn = evaluate(n[1], rr, helpers)
        return fn(*[evaluate(a, rr, helpers) for a in n[2]],
                  **{str(k): evaluate(v, rr, helpers) for k, v in n[3].items()})
    if isinstance(value, list):
        return [evaluate(v, rr, helpers) for v in value]
    if isinstance(value, dict):
        return {k: evaluate(v, rr, helpers) for k, v in value.items()}
    return value


# ---------------------------------------------------------------------------- helpers (recorder side)


def _bar_chart_column(rows: list[list[float]]) -> Any:
    """``coordinator/beliefs/{j}``: one BarChart row per belief, as one column."""
    import rerun as rr

    return rr.ComponentColumn(rr.BarChart.descriptor_values(), _ArrowBatch(tensor_rows(rows)))


HELPERS: dict[str, Callable[..., Any]] = {"bar_chart_column": _bar_chart_column}


class _ArrowBatch:
    """A ready Arrow array passed to ``rr.ComponentColumn`` (anything with ``as_arrow_array``)."""

    def __init__(self, array: Any):
        self.array = array

    def as_arrow_array(self) -> Any:
        return self.array


_TENSOR_TYPE: Any = None


def tensor_rows(rows: list[list[float]] | list[tuple[float, ...]]) -> Any:
    """The Arrow array of Rerun's TensorData, one 1-D float64 tensor per row: what ``rr.BarChart(row)``
    logs as ``BarChart:values``, for many rows at once (``rr.BarChart.columns`` takes one tensor only)."""
    global _TENSOR_TYPE
    import pyarrow as pa
    import rerun.components as rc

    if _TENSOR_TYPE is None:
        _TENSOR_TYPE = rc.TensorDataBatch(np.zeros(1)).as_arrow_array().type
    typ = _TENSOR_TYPE
    ut = typ.field("buffer").type
    n = len(rows)
    lens = np.array([len(r) for r in rows], dtype=np.uint64)
    shape = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32)), pa.array(lens, pa.uint64()),
                                     type=typ.field("shape").type)
    names = pa.nulls(n, typ.field("names").type)
    off = np.zeros(n + 1, dtype=np.int32)
    off[1:] = np.cumsum(lens)
    flat = np.fromiter((v for r in rows for v in r), dtype=np.float64, count=int(off[-1]))
    children = []
    for f in ut:
        if f.name == "F64":
            children.append(pa.ListArray.from_arrays(pa.array(off), pa.array(flat), type=f.type))
        else:
            children.append(pa.nulls(0, f.type) if f.name == "_null_markers" else pa.array([], type=f.type))
    code = ut.type_codes[[f.name for f in ut].index("F64")]
    buf = pa.Array.from_buffers(ut, n, [None, pa.py_buffer(np.full(n, code, np.int8).tobytes()),
                                        pa.py_buffer(np.arange(n, dtype=np.int32).tobytes())], children=children)
    return pa.StructArray.from_arrays([shape, names, buf], fields=list(typ))


# ---------------------------------------------------------------------------- writing


class CaptureStream:
    """A recording stream that captures into ``path`` (see the module docstring). Truthy; ``rr`` is
    :data:`RR`. Every call is written at once; a failed write is logged once and recording stops
    (the node goes on)."""

    rr = RR

    def __init__(self, path: str | Path, run_id: str, role: str, node_id: int | str, incarnation: int):
        self.path = Path(path)
        self.run_id = str(run_id)
        self.render_to: Path | None = None  # where close_recording renders the file (runtime/recording.py)
        self.follower: Any = None  # a recorder process following the file (subprocess.Popen), if any
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._times: dict[str, tuple[str, Any]] = {}
        self._times_list: list[list[Any]] = []
        self.records = 0
        self.bytes = 0
        self._write(MAGIC)
        self._record({"run": str(run_id), "role": str(role), "id": str(node_id), "incarnation": int(incarnation),
                      "pid": os.getpid(), "host": socket.gethostname()})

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
            log.warning("capture to %s failed, recording stops: %s", self.path, exc)
            self.disconnect()

    def _record(self, obj: Any) -> None:
        data = pack(obj)
        self._write(_LEN.pack(len(data)) + data)
        self.records += 1

    def set_time(self, timeline: str, *, sequence: int | None = None, duration: float | None = None,
                 timestamp: float | None = None) -> None:
        kind, value = (("sequence", int(sequence)) if sequence is not None else
                       ("duration", float(duration)) if duration is not None else
                       ("timestamp", float(timestamp)) if timestamp is not None else (None, None))
        if kind is None:
            raise TypeError("set_time needs sequence, duration or timestamp")
        if self._times.get(timeline) != (kind, value):
            self._times[timeline] = (kind, value)
            self._times_list = [[tl, kd, v] for tl, (kd, v) in self._times.items()]

    def reset_time(self) -> None:
        self._times.clear()
        self._times_list = []

    def log(self, path: str, entity: Any, *, static: bool = False) -> None:
        if self._fd is None:
            return
        self._record(["log", str(path), [] if static else self._times_list, entity, bool(static)])

    def send_columns(self, path: str, *, indexes: Any, columns: Any) -> None:
        if self._fd is None:
            return
        self._record(["cols", str(path), indexes, columns])

    def flush(self, timeout_sec: float = 0.0) -> None:
        return None

    def disconnect(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


# ---------------------------------------------------------------------------- reading


class CaptureReader:
    """Reads a capture file as it grows: :meth:`read` returns the records completed since the last
    call (header first). A cut last record is kept for the next call; ``final=True`` drops it and
    counts it in ``truncated``. A bad file stops its reading (``error`` says why)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f: Any = None
        self._buf = b""
        self._magic = False
        self.header: dict[str, Any] | None = None
        self.records = 0
        self.truncated = 0
        self.error: str | None = None

    def read(self, final: bool = False) -> list[Any]:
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
        out: list[Any] = []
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
            if n > MAX_RECORD:
                self.error = f"record of {n} bytes"
                break
            if len(buf) - pos - _LEN.size < n:
                break
            data = buf[pos + _LEN.size:pos + _LEN.size + n]
            pos += _LEN.size + n
            try:
                rec = unpack(data)
            except CaptureError as exc:
                self.error = str(exc)
                break
            if self.header is None:
                if not isinstance(rec, dict):
                    self.error = "no header"
                    break
                self.header = rec
            else:
                out.append(rec)
                self.records += 1
        self._buf = buf[pos:]
        if final:
            if self._buf and self.error is None:
                self.truncated += 1
            self._buf = b""
            self.close()
        return out

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def iter_records(path: str | Path) -> Iterator[Any]:
    """Every complete record of a capture file (header excluded)."""
    r = CaptureReader(path)
    yield from r.read(final=True)
    if r.error:
        raise CaptureError(f"{path}: {r.error}")

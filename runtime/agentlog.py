"""Reading an agent's persisted measurement log (``DIR/state/agent-{id}.msgpack``) back, damage included.

The file is a stream of msgpack maps, each one a :class:`runtime.messages.AgentLog` (docs/PROTOCOL.md).
:func:`scan_agent_log` reads every record it can and says what it could not, in bytes:

- a *cut tail*: the file ends inside a record (a process killed, or a disk full, mid-write). The
  records before it are whole; the tail is what a restarted agent truncates away.
- a *corrupt stretch*: bytes that do not decode as a record (a wrong byte, or a length that claims
  more than is there) followed by records that do. Reading resynchronises on the next record that
  decodes whole (every record starts with the map header and the ``"_v"`` key), so the records after
  a damaged one are kept, and the damage is not taken for a cut tail.
- a *corrupt tail*: bytes at the end that fail to decode for another reason than running out.

What cannot be told apart: a damaged length in the very last record, with nothing after it, reads as
a cut tail (both run out of bytes; the stream carries no checksum).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgpack

from hysense.runtime.messages import AgentLog, MessageError

_KEY_V = b"\xa2_v"  # the "_v" key every record's map starts with
SUFFIX = ".msgpack"  # an agent's log is a stream of msgpack records (AgentLog), not text
LOG_GLOB = f"agent-*{SUFFIX}"  # every agent's log in DIR/state


def log_path(out_dir: str | Path, robot: int | str) -> Path:
    """Where agent ``robot`` of the run in ``out_dir`` persists its log."""
    return Path(out_dir) / "state" / f"agent-{robot}{SUFFIX}"


def merged(records: list[AgentLog], robot: int) -> AgentLog | None:
    """Robot ``robot``'s records as one AgentLog (the newest incarnation's number), None if none."""
    own = [r for r in records if r.robot == robot]
    if not own:
        return None
    return AgentLog(robot=robot, incarnation=max(r.incarnation for r in own),
                    measurements=[m for r in own for m in r.measurements],
                    obstacles=[o for r in own for o in r.obstacles], targets=[t for r in own for t in r.targets],
                    poses=[p for r in own for p in r.poses])


@dataclasses.dataclass
class LogScan:
    records: list[AgentLog]
    size: int  # bytes in the file
    spans: list[tuple[int, int]]  # (start, end) of every record read, in file order
    cut_tail: int = 0  # bytes of a last record the file ends inside
    corrupt: list[tuple[int, int]] = dataclasses.field(default_factory=list)  # (offset, bytes) that did not decode

    @property
    def corrupt_bytes(self) -> int:
        return sum(n for _, n in self.corrupt)

    @property
    def dropped_bytes(self) -> int:
        return self.cut_tail + self.corrupt_bytes

    @property
    def clean(self) -> bool:
        """Only whole records, perhaps a cut tail after them (what a kill leaves)."""
        return not self.corrupt

    def summary(self) -> dict[str, int]:
        return {"records": len(self.records), "bytes": self.size, "cut_tail_bytes": self.cut_tail,
                "corrupt_bytes": self.corrupt_bytes, "corrupt_stretches": len(self.corrupt)}


def _one(data: bytes, pos: int) -> tuple[AgentLog | None, int, bool]:
    """(record, end, ran_out) of the record at ``pos``: the record is None when it does not decode;
    ``ran_out`` when the bytes ended inside it."""
    up = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=max(len(data) - pos, 1 << 16))
    up.feed(data[pos:])
    try:
        up.skip()
    except msgpack.OutOfData:
        return None, len(data), True
    except (ValueError, msgpack.exceptions.ExtraData, msgpack.exceptions.StackError):
        return None, pos, False
    end = pos + up.tell()
    try:
        return AgentLog.decode(data[pos:end]), end, False
    except MessageError:
        return None, end, False


def _resync(data: bytes, pos: int) -> tuple[int, AgentLog, int] | None:
    """The first record after ``pos`` that decodes whole: (start, record, end), or None."""
    i = data.find(_KEY_V, pos + 1)
    while i >= 0:
        for q in (i - 1, i - 3):  # fixmap header (1 byte), map16 header (3 bytes)
            if q > pos and (0x80 <= data[q] <= 0x8F or data[q] == 0xDE):
                rec, end, _ = _one(data, q)
                if rec is not None:
                    return q, rec, end
        i = data.find(_KEY_V, i + 1)
    return None


def scan_agent_log(data: bytes) -> LogScan:
    """Every record of ``data`` that decodes, and what did not (module docstring). One pass with one
    unpacker while the records are whole; damage costs a search for the next record."""
    scan = LogScan([], len(data), [])
    pos = 0
    while pos < len(data):
        up = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=max(len(data) - pos, 1 << 16))
        up.feed(memoryview(data)[pos:])
        base, bad, ran_out = pos, None, False
        while base + up.tell() < len(data):
            start = base + up.tell()
            try:
                up.skip()
            except msgpack.OutOfData:
                bad, ran_out = start, True
                break
            except (ValueError, msgpack.exceptions.ExtraData, msgpack.exceptions.StackError):
                bad = start
                break
            end = base + up.tell()
            try:
                rec = AgentLog.decode(data[start:end])
            except MessageError:
                bad = start
                break
            scan.records.append(rec)
            scan.spans.append((start, end))
        if bad is None:
            break
        nxt = _resync(data, bad)
        if nxt is None:
            if ran_out:
                scan.cut_tail = len(data) - bad
            else:
                scan.corrupt.append((bad, len(data) - bad))
            break
        q, rec, end = nxt
        scan.corrupt.append((bad, q - bad))
        scan.records.append(rec)
        scan.spans.append((q, end))
        pos = end
    return scan

"""The one reader of Rerun files: a finished ``.rrd`` opened with ``rerun.chunk.RrdReader``.

Everything that reads a recording after the fact goes through here: ``hysense inspect``
(recorder/inspect.py), ``hysense report`` (recorder/report.py) and ``hysense export mcap``
(bridge/mcap_export.py). :func:`open_rrd` opens a file and lists its recording and blueprint stores;
the reader's warnings (a file without a footer, cut short by a kill or not merged, is read by a scan)
are caught and kept as notes instead of printed. :func:`column` reads one column of a chunk's record
batch as Python values, the time columns as int64 (``tick`` a sequence number, ``sim_time`` in ns).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

FOOTER_NOTE = "the file has no footer (a writer was cut short, or it was not merged): read by a scan"


class RrdError(Exception):
    """The file cannot be read as a Rerun file (missing, unreadable, or holding no store)."""


@dataclasses.dataclass(frozen=True)
class Rrd:
    """An open Rerun file: its reader, its recording and blueprint stores, and what the reader warned."""

    path: Path
    reader: Any  # rerun.chunk.RrdReader
    recordings: list[Any]  # rerun.chunk.StoreEntry, in file order
    blueprints: list[Any]
    notes: list[str]

    def stream(self, store: Any = None, content: list[str] | None = None, has_timeline: str | None = None) -> Any:
        """The chunks of ``store`` (default: the first recording), optionally only those of the entity
        paths ``content`` (rerun's path expressions, e.g. ``/world/robots/**``) and of chunks on the
        timeline ``has_timeline``."""
        s = self.reader.stream(store=store)
        if content is not None or has_timeline is not None:
            s = s.filter(content=content, has_timeline=has_timeline)
        return s

    def chunks(self, store: Any = None) -> list[Any]:
        """Every chunk of ``store`` (default: the first recording)."""
        return list(self.stream(store).to_chunks())


def open_rrd(path: str | Path) -> Rrd:
    """Open the Rerun file at ``path``. Raises :class:`RrdError` if it is missing, is not a Rerun
    file, or holds neither a recording nor a blueprint."""
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.exists():
        raise RrdError(f"{path}: no such file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(str(path))
            recordings, blueprints = list(reader.recordings()), list(reader.blueprints())
        except Exception as exc:
            raise RrdError(f"{path}: not a readable Rerun file ({type(exc).__name__}: {exc})") from None
    notes = [FOOTER_NOTE if "footer" in str(w.message) else str(w.message) for w in caught]
    if not recordings and not blueprints:
        raise RrdError(f"{path}: holds no recording and no blueprint")
    return Rrd(path, reader, recordings, blueprints, notes)


def column(batch: Any, name: str) -> list[Any] | None:
    """The column ``name`` of a record batch as Python values (None if it has none); time columns
    (durations, timestamps) as int64 nanoseconds, sequence timelines as their int64 values."""
    import pyarrow as pa

    idx = batch.schema.get_field_index(name)
    if idx < 0:
        return None
    col = batch.column(idx)
    if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
        col = col.cast(pa.int64())
    return col.to_pylist()


def first(cell: Any) -> Any:
    """The first element of a component cell (a component is a list per row), or None for an empty one."""
    if isinstance(cell, list):
        return cell[0] if cell else None
    return cell

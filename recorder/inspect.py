"""``hysense inspect RUN.rrd [--json]``: what a run's recording holds, read without a viewer or GPU.

Reads the file through recorder/rrd.py (a run's ``run.rrd``, an .rrd cut short by a kill, or one
process's capture file ``DIR/rrd/*.hsrec``, rendered first) and reports:

- ``recording_id`` (and ``application_id``) of the recording; every recording in the file under
  ``recordings``;
- ``processes``: the processes that logged, from the static entities ``processes/{role}/{id}/{inc}``
  that the recorder logs for every capture file (recorder/render.py);
- ``entities``: entity path → number of rows (static rows included; rerun's own ``/__…`` paths left
  out);
- ``ticks``: ``[first, last]`` on the ``tick`` timeline (``sim_time`` likewise, in seconds);
- ``events``: every ``TextLog`` row on ``/events`` and every change of a robot's mode
  (``/robots/{id}/mode``), sorted by tick, sim time and log order, each with ``tick, sim_time, level,
  text, entity, source, kind`` (``source`` is the leading ``[tag]`` of the text, if any, e.g.
  ``launch``; ``kind`` is one of :data:`KINDS`, from the entity and the words of the text, see
  :func:`event_kind`);
- ``blueprint``: the blueprint stores in the file (application id, view names and the entity paths
  hidden by default), or null.

``inspect_rrd(path)`` is the pure function behind the command; ``--json`` prints its result.
``hysense inspect RUN.mcap`` (an export) is answered by the launcher with bridge/mcap_export.py.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from hysense.recorder import command
from hysense.recorder.rrd import Rrd, RrdError, column, first, open_rrd

APP_ID = "hysense"  # the same as runtime.recording.APP_ID (not imported: inspect needs no runtime)
TICK = "tick"
SIM_TIME = "sim_time"
_MODE_RE = re.compile(r"^/robots/([^/]+)/mode$")
_PROC_RE = re.compile(r"^/processes/([^/]+)/([^/]+)(?:/([^/]+))?$")
_TAG_RE = re.compile(r"^\[([^\]]{1,64})\]\s*")
_HIDDEN_RE = re.compile(r"^/view/[^/]+/ViewContents/overrides/(.+)/visualizers$")


KINDS = ("mode", "fault", "done", "classification", "detection", "measurement", "assignment", "other")
_KIND_WORDS = (
    ("fault", re.compile(r"\b(fault|lost|killed|exited|restart(ed)?|gone|timeout|timed out|SIG[A-Z]+)\b", re.I)),
    ("done", re.compile(r"^(\[[^\]]*\]\s*)?done\b", re.I)),
    ("classification", re.compile(r"\bclassified\b", re.I)),
    ("detection", re.compile(r"\bdetect(ed|ion)\b", re.I)),
    ("measurement", re.compile(r"\bmeasured\b", re.I)),
    ("assignment", re.compile(r"\bassign(ed|ment|ments)?\b", re.I)),
)


def event_kind(entity: str, text: str) -> str:
    """What an event is about: ``mode`` for a robot's mode entity, else the first of fault, done,
    classification, detection, measurement, assignment whose words the text has, else ``other``."""
    if _MODE_RE.match(entity):
        return "mode"
    for kind, rx in _KIND_WORDS:
        if rx.search(text):
            return kind
    return "other"


class InspectError(Exception):
    """The file cannot be read as a Rerun recording."""


# ---------------------------------------------------------------------------- reading helpers


def _row_order(batch: Any) -> list[bytes]:
    ids = column(batch, "rerun.controls.RowId")
    return [bytes(x) if x is not None else b"" for x in ids] if ids is not None else [b""] * batch.num_rows


# ---------------------------------------------------------------------------- the summary


def _blueprint_summary(rrd: Rrd, entry: Any) -> dict[str, Any]:
    views: list[dict[str, Any]] = []
    hidden: list[str] = []
    for ch in rrd.chunks(entry):
        path = str(ch.entity_path)
        rb = ch.to_record_batch()
        m = _HIDDEN_RE.match(path)
        if m is not None:
            vis = column(rb, "EntityBehavior:visible")
            if vis is not None and any(first(v) is False for v in vis):
                hidden.append("/" + m.group(1))
            continue
        cls = column(rb, "ViewBlueprint:class_identifier")
        if cls is not None:
            names = column(rb, "ViewBlueprint:display_name") or [None] * len(cls)
            origins = column(rb, "ViewBlueprint:space_origin") or [None] * len(cls)
            for c, n, o in zip(cls, names, origins, strict=True):
                views.append({"class": first(c), "name": first(n), "origin": first(o)})
    views.sort(key=lambda v: (str(v["name"]), str(v["class"])))
    return {"application_id": entry.application_id, "id": entry.recording_id, "views": views,
            "hidden": sorted(set(hidden))}


def _inspect_capture(path: Path) -> dict[str, Any]:
    """A process's capture file (``DIR/rrd/*.hsrec``, runtime/recording.py), rendered to a temporary
    .rrd by the recorder (``python -m hysense.recorder``) and summarised like one; ``notes`` say how many
    records it held, whether the last was cut and which were refused."""
    import json
    import subprocess
    import sys
    import tempfile

    from hysense.runtime.recording import RecordReader

    if not path.exists():
        raise InspectError(f"{path}: no such file")
    head = RecordReader(path)
    head.read()
    head.close()
    if head.error or head.header is None:
        raise InspectError(f"{path}: not a capture file ({head.error or 'no header'})")
    with tempfile.TemporaryDirectory(prefix="hysense-inspect-") as tmp:
        out = Path(tmp) / "capture.rrd"
        r = subprocess.run([sys.executable, "-m", "hysense.recorder", tmp, "--run-id", head.header.run, "--files",
                            str(path),
                            "-o", str(out)], capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
        try:
            summary = json.loads(r.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            raise InspectError(f"{path}: the recorder could not render it: {r.stderr.strip()[-300:]}") from None
        info = inspect_rrd(out)
    info["path"] = str(path)
    info["notes"] = [n for n in info["notes"] if "footer" not in n]
    info["notes"].append(f"capture file: {summary['records']} records rendered")
    if summary["truncated"]:
        info["notes"].append(f"its last record was cut short (the process was killed while writing it): "
                             f"{summary.get('truncated_bytes', '?')} byte(s) dropped")
    for name, n in (summary.get("corrupt_bytes") or {}).items():
        info["notes"].append(f"{name}: {n} corrupt byte(s) skipped (the records after them were read)")
    for name, err in summary["errors"].items():
        info["notes"].append(f"{name}: {err}")
    if summary["refused"]:
        info["notes"].append(f"records refused: {summary['refused']}")
    return info


def inspect_rrd(path: str | Path) -> dict[str, Any]:
    """Summarise the recording in ``path``: see the module docstring for the keys.

    ``path`` may also be a run directory (``runs/RUN``): its ``run.rrd`` is read; or one process's
    capture file ``DIR/rrd/*.hsrec``, rendered first. Raises
    :class:`InspectError` if the file is missing or is not a Rerun file."""
    path = Path(path)
    if path.is_dir():
        if not (path / "run.rrd").exists():
            raise InspectError(f"{path}: a directory without run.rrd (was the run recorded and merged?)")
        path = path / "run.rrd"
    if path.suffix == ".hsrec":
        return _inspect_capture(path)
    if path.suffix == ".mcap":  # hysense inspect reads these itself (bridge/mcap_export.py, launch/cli.py)
        raise InspectError(f"{path}: an MCAP export, not a Rerun file (`hysense inspect` reads it)")
    try:
        rrd = open_rrd(path)
    except RrdError as exc:
        raise InspectError(str(exc)) from None
    recordings, blueprints, notes = rrd.recordings, rrd.blueprints, list(rrd.notes)
    ours = [r for r in recordings if r.application_id == APP_ID] or recordings
    if len(ours) > 1:
        notes.append(f"{len(ours)} recordings in the file; this summary is of the first")
    out: dict[str, Any] = {
        "path": str(path),
        "application_id": ours[0].application_id if ours else None,
        "recording_id": ours[0].recording_id if ours else None,
        "recordings": [{"application_id": r.application_id, "recording_id": r.recording_id} for r in recordings],
        "processes": [],
        "entities": {},
        "ticks": None,
        "sim_time": None,
        "events": [],
        "blueprint": None,
        "notes": notes,
    }
    if blueprints:
        bps = [_blueprint_summary(rrd, b) for b in blueprints]
        mine = [b for b in bps if b["application_id"] == out["application_id"]] or bps
        out["blueprint"] = mine[0] if len(mine) == 1 else {"stores": mine}
    if not ours:
        return out
    rows: dict[str, int] = {}
    procs: dict[tuple[str, str, str], dict[str, Any]] = {}
    tick_lo: int | None = None
    tick_hi: int | None = None
    t_lo: int | None = None
    t_hi: int | None = None
    events: list[tuple[tuple[int, int, bytes], dict[str, Any]]] = []
    modes: list[tuple[tuple[int, int, bytes], dict[str, Any]]] = []
    for ch in rrd.chunks(ours[0]):
        ep = str(ch.entity_path)
        if ep.startswith("/__"):
            continue
        n = int(ch.num_rows)
        rows[ep] = rows.get(ep, 0) + n
        if n == 0:
            continue
        rb = ch.to_record_batch()
        ticks = column(rb, TICK) if not ch.is_static else None
        times = column(rb, SIM_TIME) if not ch.is_static else None
        present = [k for k in (ticks or []) if k is not None]
        if present:
            lo, hi = min(present), max(present)
            tick_lo = lo if tick_lo is None else min(tick_lo, lo)
            tick_hi = hi if tick_hi is None else max(tick_hi, hi)
        tpresent = [t for t in (times or []) if t is not None]
        if tpresent:
            lo, hi = min(tpresent), max(tpresent)
            t_lo = lo if t_lo is None else min(t_lo, lo)
            t_hi = hi if t_hi is None else max(t_hi, hi)
        pm = _PROC_RE.match(ep)
        if pm is not None and ch.is_static:
            _read_processes(rb, pm, procs)
        mm = _MODE_RE.match(ep)
        if ep == "/events" or mm is not None:
            texts = column(rb, "TextLog:text")
            if texts is None:
                continue
            levels = column(rb, "TextLog:level") or [None] * n
            order = _row_order(rb)
            for i in range(n):
                text = first(texts[i])
                if text is None:
                    continue
                k = ticks[i] if ticks else None
                t = times[i] if times else None
                ev = {"tick": k, "sim_time": None if t is None else round(t / 1e9, 6), "level": first(levels[i]),
                      "text": str(text), "entity": ep, "source": _source(str(text), mm),
                      "kind": event_kind(ep, str(text))}
                key = (-1 if k is None else int(k), -1 if t is None else int(t), order[i])
                (modes if mm is not None else events).append((key, ev))
    events.extend(_mode_changes(modes))
    events.sort(key=lambda x: x[0])
    out["entities"] = dict(sorted(rows.items()))
    out["processes"] = [procs[k] for k in sorted(procs, key=_proc_sort_key)]
    out["ticks"] = None if tick_lo is None else [tick_lo, tick_hi]
    out["sim_time"] = None if t_lo is None else [round(t_lo / 1e9, 6), round((t_hi or 0) / 1e9, 6)]
    out["events"] = [ev for _, ev in events]
    return out


def _read_processes(rb: Any, m: re.Match[str], procs: dict[tuple[str, str, str], dict[str, Any]]) -> None:
    cols = {name: column(rb, name) for name in ("role", "id", "incarnation", "pid", "host")}
    for i in range(rb.num_rows):
        rec: dict[str, Any] = {"role": m.group(1), "id": m.group(2), "incarnation": m.group(3)}
        for name, col in cols.items():
            if col is not None and first(col[i]) is not None:
                rec[name] = first(col[i])
        if isinstance(rec.get("incarnation"), str) and rec["incarnation"].lstrip("-").isdigit():
            rec["incarnation"] = int(rec["incarnation"])
        rec["entity"] = m.group(0)
        procs[(str(rec["role"]), str(rec["id"]), str(rec["incarnation"]))] = rec


def _proc_sort_key(k: tuple[str, str, str]) -> tuple[Any, ...]:
    order = {"launch": 0, "router": 1, "world": 2, "coordinator": 3, "agent": 4}
    role, node_id, inc = k
    return (order.get(role, 9), role, int(node_id) if node_id.isdigit() else 0, node_id,
            int(inc) if inc.lstrip("-").isdigit() else 0, inc)


def _source(text: str, mode_match: re.Match[str] | None) -> str | None:
    if mode_match is not None:
        return f"agent/{mode_match.group(1)}"
    m = _TAG_RE.match(text)
    return m.group(1) if m else None


def _mode_changes(modes: list[tuple[tuple[int, int, bytes], dict[str, Any]]]
                  ) -> list[tuple[tuple[int, int, bytes], dict[str, Any]]]:
    """Keep, per robot, only the rows whose text differs from the robot's previous one."""
    out = []
    last: dict[str, str] = {}
    for key, ev in sorted(modes, key=lambda x: x[0]):
        if last.get(ev["entity"]) != ev["text"]:
            last[ev["entity"]] = ev["text"]
            out.append((key, ev))
    return out


# ---------------------------------------------------------------------------- the command


def format_report(info: dict[str, Any]) -> str:
    """The human-readable form of :func:`inspect_rrd`'s result."""
    lines = [f"recording {info['recording_id']} (application {info['application_id']}) in {info['path']}"]
    others = [r for r in info["recordings"] if r["recording_id"] != info["recording_id"]]
    for r in others:
        lines.append(f"  also recording {r['recording_id']} (application {r['application_id']})")
    for note in info["notes"]:
        lines.append(f"note: {note}")
    ticks, st = info["ticks"], info["sim_time"]
    lines.append("ticks: " + (f"{ticks[0]} .. {ticks[1]}" if ticks else "none")
                 + (f"   sim_time: {st[0]:.2f} s .. {st[1]:.2f} s" if st else ""))
    lines.append(f"processes ({len(info['processes'])}):")
    for p in info["processes"]:
        extra = f" on {p['host']}" if p.get("host") else ""
        lines.append(f"  {p['role']:<12} id {p['id']:<4} incarnation {p.get('incarnation')!s:<18} "
                     f"pid {p.get('pid', '?')}{extra}")
    ents = info["entities"]
    lines.append(f"entities ({len(ents)}, {sum(ents.values())} rows):")
    width = max((len(e) for e in ents), default=10)
    for e, n in ents.items():
        lines.append(f"  {e:<{width}}  {n:>8}")
    bp = info["blueprint"]
    if bp is None:
        lines.append("blueprint: none")
    elif "stores" in bp:
        lines.append(f"blueprint: {len(bp['stores'])} blueprint stores")
    else:
        lines.append(f"blueprint: {len(bp['views'])} views for application {bp['application_id']}"
                     + (f"; hidden by default: {', '.join(bp['hidden'])}" if bp["hidden"] else ""))
    lines.append(f"events ({len(info['events'])}):")
    for ev in info["events"]:
        k = "-" if ev["tick"] is None else str(ev["tick"])
        t = "-" if ev["sim_time"] is None else f"{ev['sim_time']:.2f}"
        where = "" if ev["entity"] == "/events" else f" ({ev['entity']})"
        lines.append(f"  tick {k:>6}  t {t:>8} s  {str(ev['level'] or ''):<5} {ev['kind']:<14} {ev['text']}{where}")
    return "\n".join(lines)


def cmd_inspect(a: argparse.Namespace) -> int:
    try:
        info = inspect_rrd(a.rrd)
    except InspectError as exc:
        print(f"hysense: inspect: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(info, default=str))
    else:
        print(format_report(info))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``hysense inspect`` (``python -m hysense.recorder.inspect``)."""
    p = command.parser(
        "inspect", description="Read RUN.rrd with rerun.chunk.RrdReader (no viewer needed) and print the "
                               "recording id, the processes that logged, every entity path with its row count, "
                               "the tick range and the timeline of events.")
    p.add_argument("rrd", type=Path, help="a recording: DIR/run.rrd (or the run directory DIR), or one "
                                          "process's DIR/rrd/*.hsrec or *.rrd; or an export, RUN.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return command.run(cmd_inspect, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

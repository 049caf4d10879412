"""``hysense export mcap RUN``: a run as one MCAP file (profile ``ros2``, CDR), the bridge's topics and encoders.

Built from the run's recording ``run.rrd`` read with the recorder's reader of Rerun files
(recorder/rrd.py), through :class:`RecordingSource`, the one place here that knows the recording's
entity paths (docs/INTERNALS.md): nothing here reads the processes' capture files. The resolved
``scenario.json`` beside the recording gives the range sensor's reach and the fan's angles, the
class names and τ. The messages are made by bridge/convert.py and serialized by bridge/wire.py, as
the live bridge does, on the topics of bridge/convert.py, with what the recording holds:

- ``/clock`` and one ``/tf`` (every robot) per tick, and one ``/robot{i}/odom`` per robot per tick, from
  ``world/robots/{i}`` (the
  pose is the arrow's origin and direction, float32 as recorded; the twist is the difference of two
  consecutive poses over their sim time, the recording keeps no velocities); ``/robot{i}/scan`` from
  ``world/scan/{i}`` (each ray's length; a tick the robot did not sense, zero-length rays, has none);
- ``/robot{i}/goal``: the end of the committed path ``robots/{i}/path`` whenever it is logged;
- ``/hysense/obstacles``: the world's obstacles (``world/obstacles``: all of them, where the live
  bridge shows those known to the team); ``/hysense/targets``: the outlines of ``world/targets``
  coloured by each belief of ``coordinator/beliefs/{j}``, whenever one changes (classified: the
  belief's top reaches coordinator.tau);
- ``/map``: the world's obstacles (``world/obstacles``) rasterised at bridge/grid.py's resolution, the
  rest free (the recording holds the whole map, not what the team knew when); ``/hysense/coverage``:
  the coordinator's coverage grid ``world/coverage/grid`` (the image's seen cells, its scale the cell) at each
  tick it is recorded;
- ``/hysense/events``: the TextLog rows of ``events`` and of ``robots/{i}/mode``; ``/rosout``: the same
  rows with their level, logger ``hysense.coordinator`` (``events``) or ``hysense.agent.{i}``.

Each message's log and publish time is its sim time in ns (also its header stamp). The file opens with
the ``mcap`` reader, rosbags (``rosbags.rosbag2.Reader``), Foxglove, ``ros2 bag`` (Jazzy's reads a bare
``.mcap``) and ``rerun mcap convert``. :func:`inspect_mcap` is what ``hysense inspect RUN.mcap`` prints.
"""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from hysense.bridge import convert as cv
from hysense.bridge import grid, wire
from hysense.recorder.rrd import column

_ROBOT_RE = re.compile(r"^/world/robots/(\d+)$")
_SCAN_RE = re.compile(r"^/world/scan/(\d+)$")
_BELIEF_RE = re.compile(r"^/coordinator/beliefs/(\d+)$")
_PATH_RE = re.compile(r"^/robots/(\d+)/path$")
_MODE_RE = re.compile(r"^/robots/(\d+)/mode$")
_ID_RE = re.compile(r"^[a-z](\d+)")
_LEVELS = {"TRACE": cv.DEBUG, "DEBUG": cv.DEBUG, "INFO": cv.INFO, "WARN": cv.WARN, "WARNING": cv.WARN,
           "ERROR": cv.ERROR, "CRITICAL": cv.FATAL}


class ExportError(Exception):
    """The run cannot be exported (no recording, not a hysense recording)."""


class RecordingSource:
    """A run's recording as per-entity rows: the adapter between the recorder's reader (recorder/rrd.py)
    and the export."""

    def __init__(self, rrd: Path):
        from hysense.recorder.rrd import RrdError, open_rrd

        try:
            f = open_rrd(rrd)
        except RrdError as exc:
            raise ExportError(str(exc)) from None
        if not f.recordings:
            raise ExportError(f"{rrd}: holds no recording")
        self.recording_id = f.recordings[0].recording_id
        self.poses: dict[int, dict[int, tuple[float, float, float, float]]] = defaultdict(dict)  # k -> (t, x, y, θ)
        self.scans: dict[int, dict[int, np.ndarray]] = defaultdict(dict)  # k -> ranges
        self.beliefs: list[tuple[int, float, int, list[float]]] = []  # (k, t, target, belief)
        self.goals: list[tuple[int, float, int, tuple[float, float]]] = []
        self.events: list[tuple[int, float, str, str, str]] = []  # (k, t, text, level, logger name)
        self.obstacles: list[tuple[int, list[list[float]]]] = []
        self.targets: list[tuple[int, list[list[float]]]] = []
        self.coverage: list[tuple[int, np.ndarray, float]] = []  # (k, seen [i, j], cell)
        for ch in f.stream(f.recordings[0]).to_chunks():
            self._chunk(str(ch.entity_path), ch.to_record_batch())

    @staticmethod
    def _outlines(batch: Any) -> list[tuple[int, list[list[float]]]]:
        strips, labels = column(batch, "LineStrips2D:strips") or [], column(batch, "LineStrips2D:labels") or []
        out = []
        for row, labs in zip(strips, labels or [None] * len(strips), strict=False):
            for n, strip in enumerate(row or []):
                m = _ID_RE.match(labs[n]) if labs and n < len(labs) else None
                poly = [list(p) for p in strip]
                if len(poly) > 1 and poly[0] == poly[-1]:
                    poly = poly[:-1]
                out.append((int(m.group(1)) if m else n, poly))
        return out

    def _chunk(self, e: str, b: Any) -> None:
        if e == "/world/obstacles":
            self.obstacles = self._outlines(b)
            return
        if e == "/world/targets":
            self.targets = self._outlines(b)
            return
        ks, ts = column(b, "tick"), column(b, "sim_time")
        if e == "/world/coverage/grid" and ks is not None:
            for k, buf, fmt, scale in zip(ks, column(b, "Image:buffer") or [], column(b, "Image:format") or [],
                                          column(b, "Transform3D:scale") or [], strict=False):
                if buf and fmt and scale:
                    w, h = int(fmt[0]["width"]), int(fmt[0]["height"])
                    rgba = np.asarray(buf[0], dtype=np.uint8).reshape(h, w, 4)
                    self.coverage.append((int(k), rgba[:, :, 3].T > 0, float(scale[0][0])))
            return
        if ks is None or ts is None:
            return
        if m := _ROBOT_RE.match(e):
            i = int(m.group(1))
            for k, t, org, vec in zip(ks, ts, column(b, "Arrows2D:origins") or [], column(b, "Arrows2D:vectors") or [],
                                      strict=False):
                if org and vec:
                    self.poses[i][k] = (t / 1e9, org[0][0], org[0][1], math.atan2(vec[0][1], vec[0][0]))
        elif m := _SCAN_RE.match(e):
            i = int(m.group(1))
            for k, strips in zip(ks, column(b, "LineStrips2D:strips") or [], strict=False):
                seg = np.asarray(strips or [], dtype=np.float64).reshape(-1, 2, 2)
                r = np.hypot(seg[:, 1, 0] - seg[:, 0, 0], seg[:, 1, 1] - seg[:, 0, 1]).astype(np.float32)
                if len(r) and np.any(r > 0):
                    self.scans[i][k] = r
        elif m := _BELIEF_RE.match(e):
            for k, t, v in zip(ks, ts, column(b, "BarChart:values") or [], strict=False):
                if v:
                    self.beliefs.append((k, t / 1e9, int(m.group(1)), [float(x) for x in v[0]["buffer"]]))
        elif m := _PATH_RE.match(e):
            for k, t, strips in zip(ks, ts, column(b, "LineStrips2D:strips") or [], strict=False):
                if strips and strips[0]:
                    self.goals.append((k, t / 1e9, int(m.group(1)), tuple(strips[0][-1])))
        elif e == "/events" or _MODE_RE.match(e):
            m = _MODE_RE.match(e)
            who = "" if m is None else f"robot {m.group(1)} mode "
            name = "hysense.coordinator" if m is None else f"hysense.agent.{m.group(1)}"
            texts = column(b, "TextLog:text") or []
            levels = column(b, "TextLog:level") or [None] * len(texts)
            for k, t, text, level in zip(ks, ts, texts, levels, strict=False):
                if text:
                    self.events.append((k, t / 1e9, who + str(text[0]), str(level[0]) if level else "INFO", name))


def _scenario(run_dir: Path) -> dict[str, Any]:
    p = run_dir / "scenario.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ExportError(f"{p}: the run's resolved scenario is needed ({exc})") from None


def messages(src: RecordingSource, scenario: dict[str, Any]) -> list[tuple[int, str, str, Any]]:
    """Every message of the export as (time in ns, topic, type name, message), in time order."""
    wide = scenario.get("sensors", {}).get("wide", {})
    n_rays, fov, reach = int(wide.get("rays", 16)), float(wide.get("fov", math.pi)), float(wide.get("range", 10.0))
    angles = -fov / 2 + (np.arange(n_rays) + 0.5) * (fov / n_rays)  # world/sensors.py fan_angles
    classes = list(scenario.get("sensor_model", {}).get("classes", []))
    tau = float(scenario.get("coordinator", {}).get("tau", 0.9))
    out: list[tuple[int, int, str, str, Any]] = []

    def add(t: float, topic: str, msg: Any, order: int = 0) -> None:
        out.append((int(round(t * 1e9)), order, topic, cv.TOPICS[_template(topic)], msg))

    ticks = sorted({k for p in src.poses.values() for k in p})
    robots = sorted(src.poses)
    for k in ticks:
        here = [(i, src.poses[i][k]) for i in robots if k in src.poses[i]]
        t = here[0][1][0]
        add(t, cv.CLOCK, cv.clock(t))
        add(t, cv.TF, cv.tf(t, [(i, p[1:]) for i, p in here]), 1)
        for i, p in here:
            prev = src.poses[i].get(k - 1)
            vel = (0.0, 0.0)
            if prev is not None and p[0] > prev[0]:
                dt = p[0] - prev[0]
                dth = math.remainder(p[3] - prev[3], 2 * math.pi)
                vel = (((p[1] - prev[1]) * math.cos(p[3]) + (p[2] - prev[2]) * math.sin(p[3])) / dt, dth / dt)
            add(t, cv.topic(cv.ODOM, i), cv.odom(t, i, p[1:], vel), 2)
            r = src.scans[i].get(k)
            if r is not None:
                add(t, cv.topic(cv.SCAN, i), cv.scan(t, i, angles, r, reach), 3)
    t0 = min((p[0] for poses in src.poses.values() for p in poses.values()), default=0.0)
    if src.obstacles:
        add(t0, cv.OBSTACLES, cv.obstacles(t0, src.obstacles), 4)
    size = scenario.get("world", {}).get("size")
    if size:
        occ = grid.occupancy([p for _, p in src.obstacles], size, grid.RESOLUTION, all_known=True)
        add(t0, cv.MAP, cv.occupancy_grid(t0, occ, grid.RESOLUTION), 4)
    tick_dt = float(scenario.get("world", {}).get("dt", 0.1))
    for k, seen, cell in src.coverage:
        add(k * tick_dt, cv.COVERAGE, cv.occupancy_grid(k * tick_dt, grid.coverage_grid(seen), cell), 4)
    belief: dict[int, list[float]] = {}
    polys = dict(src.targets)
    by_tick: dict[int, list[tuple[float, int, list[float]]]] = defaultdict(list)
    for k, t, j, b in src.beliefs:
        by_tick[k].append((t, j, b))
    for k in sorted(by_tick):
        for _t, j, b in by_tick[k]:
            belief[j] = b
        t = by_tick[k][0][0]
        items = [(j, polys[j], belief[j], max(belief[j]) >= tau) for j in sorted(belief) if j in polys]
        if items:
            add(t, cv.TARGETS, cv.targets(t, items, classes), 5)
    for _k, t, i, xy in src.goals:
        add(t, cv.topic(cv.GOAL, i), cv.goal(t, xy), 6)
    for _k, t, text, level, name in src.events:
        add(t, cv.EVENTS, cv.event(text), 7)
        add(t, cv.ROSOUT, cv.log(t, _LEVELS.get(level.upper(), cv.INFO), name, text), 7)
    out.sort(key=lambda x: (x[0], x[1]))
    return [(ns, topic, typename, msg) for ns, _o, topic, typename, msg in out]


def _template(topic: str) -> str:
    return re.sub(r"^/robot\d+/", "/robot{i}/", topic)


def export_mcap(src_path: Path, out: Path) -> dict[str, Any]:
    """Write ``out`` from the run at ``src_path`` (a run directory or its run.rrd); the summary of
    :func:`inspect_mcap`."""
    from mcap.writer import CompressionType, Writer

    rrd = src_path / "run.rrd" if src_path.is_dir() else src_path
    if not rrd.exists():
        raise ExportError(f"{rrd}: no such recording (a run with --no-record has none)")
    src = RecordingSource(rrd)
    msgs = messages(src, _scenario(rrd.parent))
    if not msgs:
        raise ExportError(f"{rrd}: no robot poses in the recording (world/robots/*)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".part")
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="hysense export mcap")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        seq: dict[str, int] = defaultdict(int)
        for ns, topic, typename, msg in msgs:
            if typename not in schemas:
                schemas[typename] = w.register_schema(name=typename, encoding="ros2msg",
                                                      data=wire.msgdef(typename).encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=schemas[typename],
                                                     metadata={"offered_qos_profiles": ""})
            seq[topic] += 1
            w.add_message(channels[topic], log_time=ns, data=wire.to_cdr(msg, typename), publish_time=ns,
                          sequence=seq[topic])
        w.add_metadata("hysense", {"run_id": str(src.recording_id), "rmw_zenoh_design": wire.RMW_ZENOH_DESIGN})
        w.finish()
    tmp.replace(out)
    return inspect_mcap(out)


def inspect_mcap(path: Path) -> dict[str, Any]:
    """Topics (type and message count), the profile and the time range of an MCAP file."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise ExportError(f"{path}: an MCAP file without a summary (cut short?)")
    st = summary.statistics
    topics = {}
    for cid, ch in sorted(summary.channels.items(), key=lambda x: x[1].topic):
        schema = summary.schemas.get(ch.schema_id)
        topics[ch.topic] = {"type": schema.name if schema else None, "encoding": ch.message_encoding,
                            "count": st.channel_message_counts.get(cid, 0)}
    return {"path": str(path), "profile": header.profile, "messages": st.message_count, "topics": topics,
            "start": st.message_start_time / 1e9, "end": st.message_end_time / 1e9}


def format_mcap(info: dict[str, Any]) -> str:
    lines = [f"{info['path']}: MCAP, profile {info['profile']!r}, {info['messages']} messages, "
             f"time {info['start']:.3f} s .. {info['end']:.3f} s"]
    width = max((len(t) for t in info["topics"]), default=10)
    for t, d in info["topics"].items():
        lines.append(f"  {t:<{width}}  {d['count']:>8}  {d['type']} ({d['encoding']})")
    return "\n".join(lines)

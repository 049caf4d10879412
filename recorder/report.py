"""``hysense report RUN_DIR``: the paper's Fig. 7 for one run, as ``RUN_DIR/paths.png``.

Obstacles (black), targets (filled by their final MAP class, its posterior written beside them,
and marked correct / wrong / unclassified against the truth), each robot's path from its start
(circle) to its end (square), and the accurate FOV S reduced to the measured target's height band
(Fig. 4, ``runtime.fov``) at the robot's pose of every accurate measurement (red outlines; the wide
FOV G is left out, as in the paper). Behind it all, light green, the cells of the coordinator's coverage
grid that G saw by the end (``result.json`` ``coverage_grid``, ``runtime.coverage``), when the run has one.

Inputs, all in the run directory:

- ``result.json`` (``hysense run``): ``beliefs``, ``true_classes``, η, W1, D, ``coverage_grid``;
- ``scenario.json``: the resolved scenario (``runtime.scenario.load_scenario``);
- the robots' poses per tick: the world's Rerun entities ``world/robots/{id}`` in ``run.rrd``
  (read with recorder/rrd.py), or ``trajectory.npz`` (``k`` (T,), ``poses`` (T, N, 3));
- the measurements: the agents' persisted logs ``state/agent-{id}.msgpack`` (msgpack ``AgentLog``
  records: robot, target, sensor, k of each measurement).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hysense.recorder import command
from hysense.recorder.command import UsageError
from hysense.runtime.agentlog import LOG_GLOB
from hysense.runtime.scenario import Scenario, load_scenario

log = logging.getLogger("hysense.report")
ROBOT_ENTITY = re.compile(r"^/?world/robots(?:/(\d+))?(/.*)?$")
# component columns that hold a robot's position, in order of preference
POSITION_COLUMNS = ("Points2D:positions", "Arrows2D:origins", "Boxes2D:centers", "Transform3D:translation")
HEADING_COLUMNS = ("Arrows2D:vectors",)
CLASS_COLOURS = ("#8c8c8c", "#e6862e", "#7b4fb3", "#2a9d8f", "#c2185b", "#1565c0")
ROBOT_COLOURS = ("#1f77b4", "#2ca02c", "#d62728", "#17becf", "#bcbd22", "#9467bd", "#8c564b", "#e377c2")


@dataclasses.dataclass(frozen=True)
class Track:
    """One robot's poses: ``k`` (n,) ticks ascending, ``pose`` (n, 3) = x, y, θ."""

    robot: int
    k: np.ndarray
    pose: np.ndarray

    def at(self, k: int) -> np.ndarray:
        """The pose at tick k: the last one logged at or before k (the first one before the track starts)."""
        i = int(np.searchsorted(self.k, k, side="right")) - 1
        return self.pose[max(i, 0)]

    def length(self) -> float:
        d = np.diff(self.pose[:, :2], axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())


@dataclasses.dataclass(frozen=True)
class MeasurementRec:
    robot: int
    target: int
    sensor: str  # "wide" | "accurate"
    k: int


# ------------------------------------------------------------------------------ pure parts


def heading_from_motion(xy: np.ndarray, min_step: float = 1e-3) -> np.ndarray:
    """Heading θ (n,) of a path (n, 2) from its direction of motion (a unicycle moves along its heading):
    θ_i = atan2 of the step into point i+1; where the robot stands still, the last heading is kept."""
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    th = np.zeros(n)
    if n < 2:
        return th
    d = np.diff(xy, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > min_step
    ang = np.arctan2(d[:, 1], d[:, 0])
    cur = float(ang[np.argmax(moving)]) if moving.any() else 0.0
    for i in range(n - 1):
        if moving[i]:
            cur = float(ang[i])
        th[i] = cur
    th[n - 1] = cur
    return th


def accurate_footprints(
    scenario: Scenario, tracks: Mapping[int, Track], measurements: Sequence[MeasurementRec]
) -> list[tuple[int, int, np.ndarray]]:
    """(robot, target, polygon (n, 2)) of the reduced accurate FOV at each accurate measurement: the
    cone S reduced to the measured target's height band (Fig. 4) at the robot's pose at that tick."""
    from hysense.runtime.fov import fov_polygon_world, reduced_fov

    bands = {t.id: t.z_range for t in scenario.targets}
    out = []
    for m in measurements:
        if m.sensor != "accurate" or m.robot not in tracks or m.target not in bands:
            continue
        rf = reduced_fov(scenario.accurate, bands[m.target])
        if rf.empty:
            continue
        out.append((m.robot, m.target, fov_polygon_world(rf, tracks[m.robot].at(m.k))))
    return out


def target_verdicts(
    beliefs: Mapping[str, Sequence[float]], truth: Mapping[str, int], tau: float
) -> dict[int, tuple[int | None, float, str]]:
    """target → (MAP class or None without a belief, its posterior, "correct" | "wrong" | "open")."""
    out: dict[int, tuple[int | None, float, str]] = {}
    for key, b in beliefs.items():
        if not b:
            continue
        x = int(np.argmax(b))
        p = float(b[x])
        if p < tau:
            verdict = "open"
        else:
            verdict = "correct" if truth.get(str(key)) == x else "wrong"
        out[int(key)] = (x, p, verdict)
    return out


# ------------------------------------------------------------------------------ reading a run


def read_measurement_logs(state_dir: Path) -> list[MeasurementRec]:
    """Measurements in the agents' persisted logs (``state/agent-*.msgpack``: a msgpack stream of
    ``runtime.messages.AgentLog`` records, agents/log.py), deduplicated by measurement id. A file cut
    short by a kill, or with corrupt bytes, is read as far as it goes (runtime/agentlog.py); what it
    dropped is logged."""
    from hysense.runtime.agentlog import scan_agent_log

    seen: set[tuple[int, int]] = set()
    out: list[MeasurementRec] = []
    for p in sorted(Path(state_dir).glob(LOG_GLOB)):
        try:
            scan = scan_agent_log(p.read_bytes())
        except OSError:
            continue
        if scan.dropped_bytes:
            log.warning("%s: %d byte(s) dropped (%d of a cut tail, %d corrupt)", p.name, scan.dropped_bytes,
                        scan.cut_tail, scan.corrupt_bytes)
        for rec in scan.records:
            for m in rec.measurements:
                mid = (int(m.id[0]), int(m.id[1]))
                if mid not in seen:
                    seen.add(mid)
                    out.append(MeasurementRec(int(m.robot), int(m.target), str(m.sensor), int(m.k)))
    out.sort(key=lambda m: (m.k, m.robot))
    return out


def read_tracks_npz(path: Path) -> dict[int, Track]:
    """``trajectory.npz``: ``k`` (T,) and ``poses`` (T, N, 3) (x, y, θ of robot i at tick k[t])."""
    z = np.load(path)
    k = np.asarray(z["k"], dtype=np.int64)
    poses = np.asarray(z["poses"], dtype=float)
    order = np.argsort(k, kind="stable")
    return {i: Track(i, k[order], poses[order, i, :3]) for i in range(poses.shape[1])}


def read_tracks_rrd(path: Path) -> dict[int, Track]:
    """Robot poses from the world's entities of a recording: ``world/robots/{id}`` (one robot each, or
    a child such as ``world/robots/{id}/heading``) or ``world/robots`` logging every robot at once
    (instance i = robot i).

    Position: the first of ``POSITION_COLUMNS`` logged (the robot's own entity before its children);
    heading: an ``Arrows2D:vectors`` column if the world logs one for every tick, else from the
    direction of motion. One pose per tick (the last one logged).
    """
    from hysense.recorder.rrd import open_rrd

    pos: dict[int, dict[int, tuple[tuple[bool, int], np.ndarray]]] = {}
    head: dict[int, dict[int, float]] = {}
    stream = open_rrd(path).stream(content=["/world/robots", "/world/robots/**"], has_timeline="tick")
    for ch in stream:
        m = ROBOT_ENTITY.match(str(ch.entity_path))
        if m is None:
            continue
        rid = int(m.group(1)) if m.group(1) is not None else None
        child = bool(m.group(2))
        rb = ch.to_record_batch()
        names = set(rb.schema.names)
        if "tick" not in names:
            continue
        ticks = rb.column("tick").to_pylist()
        for col in POSITION_COLUMNS:
            if col in names:
                rank = (child, POSITION_COLUMNS.index(col))
                for k, v in zip(ticks, rb.column(col).to_pylist(), strict=True):
                    if k is None:
                        continue
                    for r, xy in _per_robot(v, rid):
                        have = pos.setdefault(r, {}).get(int(k))
                        if have is None or rank <= have[0]:
                            pos[r][int(k)] = (rank, xy)
                break
        for col in HEADING_COLUMNS:
            if col in names:
                for k, v in zip(ticks, rb.column(col).to_pylist(), strict=True):
                    if k is None:
                        continue
                    for r, xy in _per_robot(v, rid):
                        if np.hypot(*xy) > 1e-9:
                            head.setdefault(r, {})[int(k)] = math.atan2(float(xy[1]), float(xy[0]))
    tracks = {}
    for rid, by_k in pos.items():
        ks = np.array(sorted(by_k), dtype=np.int64)
        xy = np.array([by_k[int(k)][1] for k in ks], dtype=float)
        hk = head.get(rid, {})
        if hk and all(int(k) in hk for k in ks):
            th = np.array([hk[int(k)] for k in ks])
        else:
            th = heading_from_motion(xy)
        tracks[rid] = Track(rid, ks, np.column_stack([xy, th]))
    return tracks


def _per_robot(v: Any, rid: int | None) -> list[tuple[int, np.ndarray]]:
    """(robot, xy) pairs of one component cell: robot ``rid``'s first point, or, for a batch entity
    (rid None), instance i as robot i."""
    if v is None:
        return []
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] < 2 or a.shape[0] == 0:
        return []
    if rid is not None:
        return [(rid, a[0, :2])]
    return [(i, a[i, :2]) for i in range(a.shape[0])]


def load_tracks(run_dir: Path) -> tuple[dict[int, Track], str]:
    """The robots' tracks and where they came from (``trajectory.npz`` first, then ``run.rrd``)."""
    npz = run_dir / "trajectory.npz"
    if npz.exists():
        return read_tracks_npz(npz), npz.name
    rrd = run_dir / "run.rrd"
    if rrd.exists():
        return read_tracks_rrd(rrd), rrd.name
    return {}, "nothing (no trajectory.npz, no run.rrd)"


# ------------------------------------------------------------------------------ the figure


def coverage_cells(result: Mapping[str, Any]) -> tuple[np.ndarray, float] | None:
    """(seen (nx, ny) bool, cell size) of ``result.json``'s ``coverage_grid``, or None without one."""
    from hysense.runtime import coverage as cov

    g = result.get("coverage_grid")
    if not g:
        return None
    return cov.decode_rows(g["rows"], int(g["nx"]), int(g["ny"])), float(g["cell"])


def draw_paths(
    scenario: Scenario,
    result: Mapping[str, Any],
    tracks: Mapping[int, Track],
    measurements: Sequence[MeasurementRec],
    path: Path,
) -> dict[str, Any]:
    """Fig. 7 of the paper for one run; returns what was drawn (counts) for the caller to report."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.artist import Artist
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon

    w, h = scenario.world.size
    fig, ax = plt.subplots(figsize=(7.2, 7.2 * h / w + 0.6), dpi=120)
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.add_patch(Polygon([(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)], closed=True, fill=False, lw=1.2, ec="k"))
    for o in scenario.obstacles:
        ax.add_patch(Polygon(o.polygon, closed=True, fc="k", ec="k", zorder=2))
    covered = coverage_cells(result)
    if covered is not None:  # the covered area, behind the paths
        seen, cell = covered
        img = np.zeros((*seen.T.shape, 4))
        img[seen.T] = (0.55, 0.85, 0.55, 0.45)
        ax.imshow(img, origin="lower", extent=(0, seen.shape[0] * cell, 0, seen.shape[1] * cell),
                  interpolation="nearest", zorder=0)
        ax.set_xlim(0, w)
        ax.set_ylim(0, h)

    classes = list(scenario.sensor_model.classes)
    verdicts = target_verdicts(
        result.get("beliefs", {}), result.get("true_classes", {}), scenario.coordinator.tau
    )
    truth = result.get("true_classes", {})
    marks = {"correct": "✓", "wrong": "✗", "open": "?"}
    prior_max = max(scenario.sensor_model.prior)
    for t in scenario.targets:
        x, p, verdict = verdicts.get(t.id, (None, 0.0, "open"))
        informed = x is not None and (verdict != "open" or p > prior_max + 0.05)
        colour = CLASS_COLOURS[x % len(CLASS_COLOURS)] if informed and x is not None else "white"
        alpha = 0.3 + 0.7 * p if informed else 1.0
        ax.add_patch(
            Polygon(
                t.polygon,
                closed=True,
                fc=colour,
                alpha=alpha,
                ec="0.3",
                lw=0.8,
                zorder=3,
                ls="-" if t.grounded else "--",
            )
        )
        c = np.mean(np.asarray(t.polygon), axis=0)
        tc = truth.get(str(t.id))
        label = f"T{t.id} {marks[verdict]}"
        if informed and x is not None:
            label += f"\n{classes[x] if x < len(classes) else x} {p:.2f}"
        if verdict == "wrong" and tc is not None:
            label += f"\n(true {classes[tc] if tc < len(classes) else tc})"
        ax.annotate(
            label,
            c,
            xytext=(0, 9),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=5.5,
            color="darkred" if verdict == "wrong" else "0.15",
            zorder=6,
        )

    feet = accurate_footprints(scenario, tracks, measurements)
    for _, _, poly in feet:
        ax.add_patch(Polygon(poly, closed=True, fill=False, ec="red", lw=0.5, alpha=0.45, zorder=4))
    for rid, tr in sorted(tracks.items()):
        col = ROBOT_COLOURS[rid % len(ROBOT_COLOURS)]
        ax.plot(tr.pose[:, 0], tr.pose[:, 1], color=col, lw=1.1, zorder=5)
        ax.plot(*tr.pose[0, :2], marker="o", ms=5, color=col, mec="k", mew=0.5, zorder=7)
        ax.plot(*tr.pose[-1, :2], marker="s", ms=6, color="#b8860b", mec="k", mew=0.6, zorder=7)

    handles: list[Artist] = [
        Line2D([], [], color=ROBOT_COLOURS[i % len(ROBOT_COLOURS)], lw=1.2, label=f"robot {i}")
        for i in sorted(tracks)
    ]
    handles += [
        Patch(fc=CLASS_COLOURS[i % len(CLASS_COLOURS)], ec="0.3", label=f"belief: {c}")
        for i, c in enumerate(classes)
    ]
    handles += [
        Patch(fill=False, ec="red", label="accurate FOV at a measurement"),
        Patch(fc="k", label="obstacle"),
        *([Patch(fc=(0.55, 0.85, 0.55, 0.45), label="seen by the wide FOV")] if covered is not None else []),
        Line2D([], [], ls="", marker="o", color="0.5", mec="k", label="start"),
        Line2D([], [], ls="", marker="s", color="#b8860b", mec="k", label="end"),
        Patch(fc="white", ec="0.3", ls="--", label="airborne target"),
        Line2D([], [], ls="", label="T ✓ correct, ✗ wrong,"),
        Line2D([], [], ls="", label="   ? not classified (max b < τ)"),
    ]
    ax.legend(handles=handles, fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    eta = result.get("eta")
    eta_txt = f"{float(eta):.4f}" if eta is not None else "?"
    ax.set_title(
        f"{scenario.name} seed {scenario.seed}: policy {result.get('policy', scenario.mission.policy)}, "
        f"targets known {result.get('known_targets', '?')} | W1 = {result.get('W1', '?')}, "
        f"D = {float(result.get('distance', math.nan)):.0f} m, η = {eta_txt}",
        fontsize=8,
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return {
        "robots": len(tracks),
        "footprints": len(feet),
        "accurate_measurements": sum(1 for m in measurements if m.sensor == "accurate"),
        "covered_cells": int(covered[0].sum()) if covered is not None else None,
    }


def make_report(run_dir: Path, out: Path | None = None) -> tuple[Path, dict[str, Any]]:
    import json

    run_dir = Path(run_dir)
    result_path = run_dir / "result.json"
    scen_path = run_dir / "scenario.json"
    for p in (result_path, scen_path):
        if not p.exists():
            raise FileNotFoundError(f"{p}: missing (is {run_dir} the directory of a `hysense run`?)")
    result = json.loads(result_path.read_text())
    scenario = load_scenario(scen_path)
    tracks, source = load_tracks(run_dir)
    measurements = read_measurement_logs(run_dir / "state")
    dst = out or (run_dir / "paths.png")
    drawn = draw_paths(scenario, result, tracks, measurements, dst)
    drawn["poses_from"] = source
    return dst, drawn


def cmd_report(a: argparse.Namespace) -> int:
    from hysense.recorder.rrd import RrdError

    try:
        dst, drawn = make_report(Path(a.run_dir), Path(a.out) if a.out else None)
    except (FileNotFoundError, RrdError) as exc:
        raise UsageError(str(exc)) from None
    print(
        f"paths:   {dst} ({drawn['robots']} robots from {drawn['poses_from']}, "
        f"{drawn['footprints']} accurate-FOV footprints of {drawn['accurate_measurements']} "
        "accurate measurements" + (f", {drawn['covered_cells']} coverage cells seen by G behind them"
                                   if drawn.get("covered_cells") is not None else "") + ")"
    )
    if not drawn["robots"]:
        print(
            "hysense: no robot poses found in the run (no trajectory.npz, no world/robots in run.rrd)",
            file=sys.stderr,
        )
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``hysense report`` (``python -m hysense.recorder.report``)."""
    p = command.parser("report", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", metavar="RUN_DIR", help="directory of one `hysense run` (with result.json)")
    p.add_argument("-o", "--out", metavar="FILE", help="image file (default RUN_DIR/paths.png)")
    return command.run(cmd_report, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

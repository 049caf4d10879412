"""How each record type is drawn: one function per type of runtime/records.py, real ``rr.log`` and
``rr.send_columns`` calls on one ``rr.RecordingStream`` (entity paths also in docs/INTERNALS.md).

Every function takes the stream, the :class:`Scene` (what earlier records told: the world's scene,
class names) and a list of records of its type from one file, in order, and draws them; records
with a tick are put on the timelines ``tick`` and ``sim_time``. Records that arrive together (a
pump of the recorder) are sent as columns where an entity gets a row per tick. A record that cannot
be drawn raises :class:`RenderError` (or whatever rerun raises); the caller then draws the records
one by one, so that only the bad one is refused (recorder/session.py). The map is drawn in the world
frame, y up: :func:`orient` mirrors the 2-D view's y-down default once for all of its entities.

Entities, by record type:

- ``Header``: ``processes/{role}/{id}/{incarnation}`` (static AnyValues: role, id, incarnation, pid, host);
- ``WorldScene``: ``world/map`` (the workspace's border), ``world/obstacles``, ``world/targets``
  (labelled ``t{id} z{lo}–{hi}``: the target's id and its height band, m; red: grounded, green:
  airborne), static; and ``legend`` (a static markdown TextDocument explaining the map);
- ``TruthScene``: ``truth/targets`` (filled in the true class's colour, labelled class and λ), static;
- ``WorldFrame``: ``world/robots/{i}`` (Arrows2D: position and heading, labelled ``r{i}``),
  ``world/scan/{i}`` (the range fan: a segment from the robot to each ray's end; zero-length rays on a
  tick it did not sense), ``world/fov/{i}`` (G and each band's accurate FOV, every ``fov_every``
  ticks), ``world/measurements`` (a point at each measuring robot);
- ``Event``: ``events`` (TextLog); ``Truth``: ``truth/summary`` (TextLog at the final tick);
- ``ModeChange``: ``robots/{i}/mode`` (TextLog ``r{i} mode[: events]``);
- ``TreeUpdate``: ``robots/{i}/milestones`` (Points2D labelled with R, green feasible, red not),
  ``robots/{i}/tree`` (the predicted paths), ``robots/{i}/path`` (the committed path in the mode's
  colour); each a Clear when empty;
- ``AgentPose``: ``robots/{i}/position`` (a point in the mode's colour); ``Trajectory``:
  ``robots/{i}/trajectory``;
- ``BeliefRow``: ``coordinator/beliefs/{j}`` (BarChart of b_j), ``coordinator/belief_bars/{j}``
  (the same belief as labelled bars on a shared 0–1 axis, for the Beliefs view; the axes, class names
  and titles are the static ``coordinator/belief_bars/axes``), ``coordinator/entropy/{j}``,
  ``coordinator/value/{j}`` (Scalars, with a static SeriesLines naming ``target j`` in its colour);
- ``Assignments``: ``coordinator/assignments`` (LineStrips2D robot → target centroid, labelled
  ``r→j``, or a Clear);
- ``Coverage``: ``world/coverage/grid`` (the cells the team's G has seen, a translucent green image of
  ``nx`` × ``ny`` cells, scaled to the map by its own transform, under everything else) and
  ``world/coverage/goals`` (in map coordinates: a sibling of the grid, not under its scale; each
  robot's goal, the frontier it heads for, labelled ``r{i}``);
- ``Progress``: ``metrics/classified`` and ``metrics/classified_per_metre`` (Scalars; static
  SeriesLines names);
- ``ScoreCurve`` (the launcher's, at the end: the coordinator's belief changes joined with the truth):
  ``metrics/score``, ``metrics/confirmed``, ``metrics/wrong``, ``metrics/team_distance`` and
  ``metrics/entropy`` (Scalars at each row's tick).
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from hysense.runtime.coverage import decode_rows
from hysense.runtime.messages import Coverage, Message, Truth
from hysense.runtime.recording import SIM_TIME, TICK, process_entity
from hysense.runtime.records import (
    AgentPose,
    Assignments,
    BeliefRow,
    Event,
    Header,
    ModeChange,
    Progress,
    ScoreCurve,
    Trajectory,
    TreeUpdate,
    TruthScene,
    WorldFrame,
    WorldScene,
)

CLASS_COLOURS = ((140, 140, 140), (230, 134, 46), (123, 79, 179), (42, 157, 143), (194, 24, 91), (21, 101, 192))
MAP_BORDER = (200, 200, 200)
OBSTACLE = (150, 150, 150)
GROUNDED = (220, 60, 60)
AIRBORNE = (60, 190, 80)
MODE_COLOURS = {"explore": (60, 140, 255), "exploit": (255, 120, 30), "idle": (150, 150, 150),
                "avoid": (230, 40, 200)}
OTHER_MODE = (200, 200, 200)
MODE_NAMES = {"explore": "blue", "exploit": "orange", "idle": "grey", "avoid": "magenta"}
ROBOT = (90, 170, 255)
SCAN = (120, 180, 255, 110)
FOV_G = (80, 130, 255)
FOV_S = (255, 170, 40)
MEASURED = (255, 220, 0)
COVERED = (60, 200, 90, 70)  # RGBA: a seen cell of the coverage grid


# The map's entity trees. Rerun's 2-D view draws y down (the image convention) and has no setting for
# it; the map is in the world frame, y up (docs/SCENARIO.md). So each tree gets one static transform
# that mirrors y, and every picture of the map (the viewer, its screenshots, hysense report) has y up.
# Labels are drawn upright whatever the transform; a hovered point still shows its world coordinates.
MAP_ROOTS = ("world", "robots", "truth", "coordinator/assignments")
Y_UP_SCALE = (1.0, -1.0, 1.0)


def orient(rec: rr.RecordingStream) -> None:
    """Put the map's trees in a y-up frame (a static transform on each, see MAP_ROOTS)."""
    for path in MAP_ROOTS:
        rec.log(path, rr.Transform3D(scale=list(Y_UP_SCALE)), static=True)


class RenderError(ValueError):
    """A record that cannot be drawn (it disagrees with the scene it belongs to)."""


def target_colour(j: int, order: Sequence[int] = ()) -> tuple[int, int, int]:
    """A colour per target, the same in every chart: the scenario's n targets (``order``) take n
    evenly spaced hues, visited in steps of about 0.38·n so that neighbours differ; a target not
    in ``order`` a golden-ratio hue by id."""
    if j in order:
        n = len(order)
        step = next(s for s in range(max(1, round(0.382 * n)), n + 1) if math.gcd(s, n) == 1)
        h = (order.index(j) * step % n) / n
    else:
        h = (0.13 + 0.618034 * j) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.65, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


@dataclass
class Scene:
    """What the records seen so far tell the drawing of later ones."""

    world: WorldScene | None = None
    classes: tuple[str, ...] = ()
    belief_targets: list[int] = field(default_factory=list)  # targets laid out in the Beliefs view
    named: set[str] = field(default_factory=set)  # series whose static SeriesLines are logged


def _times(ks: Sequence[int], ts: Sequence[float]) -> list[Any]:
    return [rr.TimeColumn(TICK, sequence=np.asarray(ks, dtype=np.int64)),
            rr.TimeColumn(SIM_TIME, duration=np.asarray(ts, dtype=np.float64))]


def _at(rec: rr.RecordingStream, k: int, t: float) -> None:
    rec.set_time(TICK, sequence=int(k))
    rec.set_time(SIM_TIME, duration=float(t))


def _closed(poly: Any) -> np.ndarray:
    p = np.asarray(poly, dtype=float)
    return np.vstack([p, p[:1]])


# ---------------------------------------------------------------------------- header, world


def header(rec: rr.RecordingStream, scene: Scene, recs: list[Header]) -> None:
    for h in recs:
        rec.log(process_entity(h.role, h.id, h.incarnation),
                rr.AnyValues(role=h.role, id=h.id, incarnation=h.incarnation, pid=h.pid, host=h.host), static=True)


def world_scene(rec: rr.RecordingStream, scene: Scene, recs: list[WorldScene]) -> None:
    for s in recs:
        w, h = s.size
        rec.log("world/map", rr.LineStrips2D([[(0.0, 0.0), (w, 0.0), (w, h), (0.0, h), (0.0, 0.0)]],
                                             colors=[MAP_BORDER], radii=[0.08]), static=True)
        if s.obstacles:
            rec.log("world/obstacles", rr.LineStrips2D(
                [_closed(o.polygon) for o in s.obstacles], colors=[OBSTACLE], radii=[0.06],
                labels=[f"o{o.id}" for o in s.obstacles]), static=True)
        if s.targets:
            rec.log("world/targets", rr.LineStrips2D(
                [_closed(t.polygon) for t in s.targets],
                colors=[GROUNDED if t.grounded else AIRBORNE for t in s.targets], radii=[0.05],
                labels=[f"t{t.id} z{t.z_range[0]:g}–{t.z_range[1]:g}" for t in s.targets]), static=True)
        rec.log("legend", rr.TextDocument(legend_text(s), media_type=rr.MediaType.MARKDOWN), static=True)
        scene.world = s


def legend_text(s: WorldScene) -> str:
    modes = ", ".join(f"{m} {MODE_NAMES[m]}" for m in MODE_COLOURS)
    return "\n".join([
        "## Map",
        f"- Workspace {s.size[0]:g} m × {s.size[1]:g} m (light grey border); obstacles `o{{id}}` in grey.",
        "- Targets: `t3 z2.5–3.5` is target 3, whose class can be read between heights 2.5 and 3.5 m "
        "(the band the accurate sensor S must cover). **Red** outline: grounded (blocks robots); "
        "**green**: airborne (robots pass under it).",
        "- Robots: a blue arrow `r{id}` (position and heading); the pale blue fan is its range scan, "
        "the blue outline its wide FOV G and the orange ones, per height band, the accurate FOV S.",
        f"- Each robot's committed path and position dot take its mode's colour ({modes}); thin grey "
        "lines: its local tree; small dots: its milestones, green feasible, red not (hover for R); "
        "dark grey: its trajectory.",
        "- Lines `r→j`: robot r is assigned target j. Yellow dots: where a measurement was taken.",
        "- Green cells (behind everything): where the team's wide FOV G has looked, the coordinator's "
        "coverage grid; blue dots `r{id}` on it: each robot's goal, the frontier it heads for.",
        "- `/truth` (hidden; tick it in the Map's entity list) fills each target in its true class's colour.",
        "",
        "## Beliefs",
        "Each target's belief b_j over the classes, as bars on one 0–1 scale; a class has the same "
        "colour in every panel.",
        "",
        "## Tables",
        "Events and robot modes, with their sim time (s; tick k is at k·dt). Each robot-mode line starts "
        "with its robot, `r{id}`.",
    ])


def truth_scene(rec: rr.RecordingStream, scene: Scene, recs: list[TruthScene]) -> None:
    for s in recs:
        if not s.targets:
            continue
        rec.log("truth/targets", rr.LineStrips2D(
            [_closed(t.polygon) for t in s.targets],
            colors=[CLASS_COLOURS[t.true_class % len(CLASS_COLOURS)] for t in s.targets], radii=[0.12],
            labels=[f"t{t.id}: {t.class_name} ({t.condition_name})" for t in s.targets]), static=True)


def truth(rec: rr.RecordingStream, scene: Scene, recs: list[Truth]) -> None:
    for tr in recs:
        dist = ", ".join(f"{r.id}: {r.distance:.1f} m" for r in tr.robots)
        _at(rec, tr.k, tr.t)
        rec.log("truth/summary", rr.TextLog(
            f"k={tr.k} collisions {dict(tr.collisions)}; distance {dist}; "
            f"measurements wide {tr.measurements_wide}, accurate {tr.measurements_accurate}; "
            f"ignored commands {tr.ignored_commands}", level="INFO"))


def _ray_ends(poses: np.ndarray, ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The end of every ray, (T, N, n, 2) float32, from poses (T, N, 3) and ranges (T, N, n) (NaN: the
    robot did not sense; its rays end where it stands)."""
    a = poses[..., 2:3] + angles
    xy = poses[..., None, :2]
    ends = np.stack([xy[..., 0] + ranges * np.cos(a), xy[..., 1] + ranges * np.sin(a)], axis=-1)
    return np.where(np.isnan(ranges)[..., None], xy, ends).astype(np.float32)


def _place(poses: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """A robot-frame outline (m, 2) placed at each pose (F, 3): (F, m, 2) float32."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x = poses[:, :1] + c * shape[None, :, 0] - s * shape[None, :, 1]
    y = poses[:, 1:2] + s * shape[None, :, 0] + c * shape[None, :, 1]
    return np.stack([x, y], axis=-1).astype(np.float32)


def _check_frame(s: WorldScene, f: WorldFrame) -> None:
    if len(f.poses) != s.robots:
        raise RenderError(f"tick {f.k}: {len(f.poses)} poses for {s.robots} robots")
    if len(f.ranges) != len(f.sensing) * len(s.scan_angles):
        raise RenderError(f"tick {f.k}: {len(f.ranges)} ranges for {len(f.sensing)} robots of "
                          f"{len(s.scan_angles)} rays")
    if any(not 0 <= r < s.robots for r in f.sensing):
        raise RenderError(f"tick {f.k}: a sensing robot out of range")


def world_frames(rec: rr.RecordingStream, scene: Scene, recs: list[WorldFrame]) -> None:
    s = scene.world
    if s is None:
        raise RenderError("a world frame before the world's scene")
    for f in recs:
        _check_frame(s, f)
    n, T, n_rays = s.robots, len(recs), len(s.scan_angles)
    angles = np.asarray(s.scan_angles, dtype=float)
    ks = [f.k for f in recs]
    ts = [f.t for f in recs]
    idx = _times(ks, ts)
    poses64 = np.array([f.poses for f in recs], dtype=float).reshape(T, n, 3)
    poses = poses64.astype(np.float32)
    ranges = np.full((T, n, n_rays), np.nan)
    for i, f in enumerate(recs):
        if f.sensing:
            ranges[i, f.sensing] = np.asarray(f.ranges, dtype=float).reshape(len(f.sensing), n_rays)
    ends = _ray_ends(poses64, ranges, angles)
    length = 2.0 * s.robot_radius
    seg = np.empty((T, n_rays, 2, 2), dtype=np.float32)
    for i in range(n):
        xy = poses[:, i, :2]
        vec = np.stack([np.cos(poses[:, i, 2]), np.sin(poses[:, i, 2])], axis=1) * length
        rec.send_columns(f"world/robots/{i}", indexes=idx, columns=rr.Arrows2D.columns(
            origins=xy, vectors=vec, labels=[f"r{i}"] * T, colors=np.tile(ROBOT, (T, 1)).astype(np.uint8)))
        seg[:, :, 0, :] = xy[:, None, :]
        seg[:, :, 1, :] = ends[:, i]
        rec.send_columns(f"world/scan/{i}", indexes=idx, columns=rr.LineStrips2D.columns(
            strips=seg.reshape(-1, 2, 2), colors=np.tile(SCAN, (T * n_rays, 1)).astype(np.uint8),
        ).partition(np.full(T, n_rays)))
    fov = [i for i, f in enumerate(recs) if f.k % s.fov_every == 0]
    if fov and s.fov_outlines:
        outl = [np.asarray(o, dtype=float) for o in s.fov_outlines]
        m = max(len(o) for o in outl)  # padded to one length (the last vertex repeated): one array for all
        outl = [np.vstack([o, np.repeat(o[-1:], m - len(o), axis=0)]) for o in outl]
        fidx = _times([ks[i] for i in fov], [ts[i] for i in fov])
        fp = poses64[fov]
        per = np.array([FOV_G] + [FOV_S] * (len(outl) - 1), dtype=np.uint8)
        fcol = np.tile(per, (len(fov), 1))
        for i in range(n):
            strips = np.stack([_place(fp[:, i], o) for o in outl], axis=1)  # (F, per, m, 2)
            rec.send_columns(f"world/fov/{i}", indexes=fidx, columns=rr.LineStrips2D.columns(
                strips=strips.reshape(-1, m, 2), colors=fcol).partition(np.full(len(fov), len(outl))))
    meas = [f for f in recs if f.measured]
    if meas:
        pts = np.array([p for f in meas for p in f.measured], dtype=np.float32)
        rec.send_columns("world/measurements", indexes=_times([f.k for f in meas], [f.t for f in meas]),
                         columns=rr.Points2D.columns(
                             positions=pts, colors=np.tile(MEASURED, (len(pts), 1)).astype(np.uint8),
                             radii=np.full(len(pts), 0.3, dtype=np.float32)).partition([len(f.measured) for f in meas]))


def events(rec: rr.RecordingStream, scene: Scene, recs: list[Event]) -> None:
    rec.send_columns("events", indexes=_times([e.k for e in recs], [e.t for e in recs]),
                     columns=rr.TextLog.columns(text=[e.line for e in recs], level=[e.level for e in recs]))


# ---------------------------------------------------------------------------- agents


def mode_changes(rec: rr.RecordingStream, scene: Scene, recs: list[ModeChange]) -> None:
    for m in recs:
        _at(rec, m.k, m.t)
        text = m.mode if not m.events else f"{m.mode}: {'; '.join(m.events)}"
        rec.log(f"robots/{m.robot}/mode", rr.TextLog(f"r{m.robot} {text}", level="INFO"))


def tree_updates(rec: rr.RecordingStream, scene: Scene, recs: list[TreeUpdate]) -> None:
    for u in recs:
        if not len(u.milestones) == len(u.values) == len(u.feasible):
            raise RenderError(f"tick {u.k}: milestones, values and feasible differ in length")
    for u in recs:
        base = f"robots/{u.robot}"
        _at(rec, u.k, u.t)
        if u.milestones:
            feas = np.asarray(u.feasible, dtype=bool)
            cols = np.where(feas[:, None], np.array([40, 200, 80]), np.array([200, 60, 60])).astype(np.uint8)
            rec.log(f"{base}/milestones", rr.Points2D(
                np.asarray(u.milestones, dtype=float), colors=cols, radii=[0.12],
                labels=["-inf" if v is None else f"{v:.3g}" for v in u.values]))
        else:
            rec.log(f"{base}/milestones", rr.Clear(recursive=False))
        if u.branches:
            rec.log(f"{base}/tree", rr.LineStrips2D([np.asarray(b, dtype=float) for b in u.branches],
                                                    colors=[(120, 120, 120)], radii=[0.03]))
        else:
            rec.log(f"{base}/tree", rr.Clear(recursive=False))
        if len(u.path) >= 2:
            rec.log(f"{base}/path", rr.LineStrips2D([np.asarray(u.path, dtype=float)],
                                                    colors=[MODE_COLOURS.get(u.mode, OTHER_MODE)], radii=[0.08]))
        else:
            rec.log(f"{base}/path", rr.Clear(recursive=False))


def agent_poses(rec: rr.RecordingStream, scene: Scene, recs: list[AgentPose]) -> None:
    by: dict[int, list[AgentPose]] = {}
    for p in recs:
        by.setdefault(p.robot, []).append(p)
    for r, ps in by.items():
        rec.send_columns(f"robots/{r}/position", indexes=_times([p.k for p in ps], [p.t for p in ps]),
                         columns=rr.Points2D.columns(
                             positions=np.array([(p.x, p.y) for p in ps], dtype=np.float32),
                             colors=np.array([MODE_COLOURS.get(p.mode, OTHER_MODE) for p in ps], dtype=np.uint8),
                             radii=np.full(len(ps), 0.35, dtype=np.float32)))


def trajectories(rec: rr.RecordingStream, scene: Scene, recs: list[Trajectory]) -> None:
    for tr in recs:
        _at(rec, tr.k, tr.t)
        pts = np.asarray(tr.points, dtype=np.float32).reshape(-1, 2)
        rec.log(f"robots/{tr.robot}/trajectory", rr.LineStrips2D([pts], colors=[(90, 90, 90)], radii=[0.05]))


# ---------------------------------------------------------------------------- coordinator


def _name_series(rec: rr.RecordingStream, scene: Scene, path: str, name: str,
                 colour: tuple[int, int, int] | None = None) -> None:
    if path in scene.named:
        return
    rec.log(path, rr.SeriesLines(names=[name], colors=[colour] if colour else None), static=True)
    scene.named.add(path)


def belief_rows(rec: rr.RecordingStream, scene: Scene, recs: list[BeliefRow]) -> None:
    from hysense.recorder.beliefs import belief_bars

    for b in recs:
        if scene.classes and len(b.belief) != len(scene.classes):
            raise RenderError(f"tick {b.k}: a belief over {len(b.belief)} classes, the scenario has "
                              f"{len(scene.classes)}")
    for b in recs:
        _at(rec, b.k, b.t)
        rec.log(f"coordinator/beliefs/{b.target}", rr.BarChart(np.asarray(b.belief, dtype=np.float64)))
        belief_bars(rec, scene, b)
    by: dict[int, list[BeliefRow]] = {}
    for b in recs:
        by.setdefault(b.target, []).append(b)
    for j, bs in by.items():
        idx = _times([b.k for b in bs], [b.t for b in bs])
        for what in ("entropy", "value"):
            path = f"coordinator/{what}/{j}"
            _name_series(rec, scene, path, f"target {j}", target_colour(j, scene.belief_targets))
            rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(
                scalars=np.array([getattr(b, what) for b in bs], dtype=np.float64)))


def assignments(rec: rr.RecordingStream, scene: Scene, recs: list[Assignments]) -> None:
    for a in recs:
        _at(rec, a.k, a.t)
        if a.lines:
            rec.log("coordinator/assignments", rr.LineStrips2D(
                [[ln.start, ln.end] for ln in a.lines], labels=[f"{ln.robot}→{ln.target}" for ln in a.lines],
                radii=[0.08]))
        else:
            rec.log("coordinator/assignments", rr.Clear(recursive=False))


def progress(rec: rr.RecordingStream, scene: Scene, recs: list[Progress]) -> None:
    _name_series(rec, scene, "metrics/classified", "classified targets")
    _name_series(rec, scene, "metrics/classified_per_metre", "classified per metre (truth unknown)")
    ks = [p.k for p in recs]
    ts = [p.t for p in recs]
    n = np.array([p.classified for p in recs], dtype=np.float64)
    d = np.array([p.distance for p in recs], dtype=np.float64)
    per_metre = np.divide(n, d, out=np.zeros_like(n), where=d > 0)  # as Coordinator.classified_per_metre
    rec.send_columns("metrics/classified", indexes=_times(ks, ts), columns=rr.Scalars.columns(scalars=n))
    rec.send_columns("metrics/classified_per_metre", indexes=_times(ks, ts),
                     columns=rr.Scalars.columns(scalars=per_metre))


SCORE_SERIES = (("score", "score (confirmed − wrong_cost · wrong)"), ("confirmed", "confirmed (right, max b ≥ τ)"),
                ("wrong", "wrong (max b ≥ τ, wrong class)"), ("distance", "team distance (m)"),
                ("entropy", "summed entropy of the beliefs (bits)"))


def score_curve(rec: rr.RecordingStream, scene: Scene, recs: list[ScoreCurve]) -> None:
    for sc in recs:
        if not sc.points:
            continue
        idx = _times([p.k for p in sc.points], [p.t for p in sc.points])
        for what, name in SCORE_SERIES:
            path = f"metrics/{'team_distance' if what == 'distance' else what}"
            _name_series(rec, scene, path, name)
            rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(
                scalars=np.array([getattr(p, what) for p in sc.points], dtype=np.float64)))


def coverage(rec: rr.RecordingStream, scene: Scene, recs: list[Coverage]) -> None:
    for c in recs:
        try:
            seen = decode_rows(c.rows, c.nx, c.ny)  # (nx, ny)
        except ValueError as exc:
            raise RenderError(f"tick {c.k}: {exc}") from None
        rgba = np.zeros((c.ny, c.nx, 4), dtype=np.uint8)  # image row j is the cells of y index j
        rgba[seen.T] = COVERED
        rec.reset_time()  # the grid has a tick, no sim time of its own
        rec.set_time(TICK, sequence=int(c.k))
        rec.log("world/coverage/grid", rr.Image(rgba, draw_order=-10.0),
                rr.Transform3D(scale=[c.cell, c.cell, 1.0]))
        if c.goals:
            ids = sorted(c.goals)
            rec.log("world/coverage/goals", rr.Points2D([c.goals[i] for i in ids], labels=[f"r{i}" for i in ids],
                                                        colors=[FOV_G] * len(ids), radii=[0.4]))
        else:
            rec.log("world/coverage/goals", rr.Clear(recursive=False))


RENDER: dict[type[Message], Callable[[rr.RecordingStream, Scene, list[Any]], None]] = {
    Header: header, WorldScene: world_scene, TruthScene: truth_scene, WorldFrame: world_frames,
    Event: events, Truth: truth, ModeChange: mode_changes, TreeUpdate: tree_updates,
    AgentPose: agent_poses, Trajectory: trajectories, BeliefRow: belief_rows,
    Assignments: assignments, Progress: progress, Coverage: coverage, ScoreCurve: score_curve,
}

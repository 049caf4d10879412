"""Rerun logging of the world (entity paths of docs/INTERNALS.md), cheap by construction.

Static, once: ``world/map`` (workspace boundary), ``world/obstacles`` and ``world/targets`` (outlines,
labelled by id; airborne targets dashed in another colour), and the truth under ``truth/``:
``truth/targets`` coloured and labelled by true class and condition λ.

Per tick, buffered and written every ``flush_every`` ticks with one ``send_columns`` per entity (a
``log`` call costs about 0.1 ms; a column of ten ticks costs about the same):
- ``world/robots/{id}``: Arrows2D, origin = position, vector = heading (length 2·radius);
- ``world/scan/{id}``: the range fan as line segments from the robot to each ray's end;
- ``world/fov/{id}``: the outlines of G and of the accurate FOV reduced to each target band (one
  strip each), every ``fov_every`` ticks (they move with the robot; a lower rate is enough to see them);
- ``world/measurements``: a point at each measuring robot's position, per tick with measurements.
End of run: ``truth/summary`` (TextLog: collisions, distances, measurements) from :meth:`WorldViz.truth`.
Rare events (an agent lost or joined, a barrier that held commands) go to ``events`` (TextLog).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from runtime import fov as fovmod
from runtime.capture import RR
from runtime.messages import Measurement, Truth
from runtime.recording import SIM_TIME, TICK, set_time
from runtime.scenario import Scenario

CLASS_COLOURS = ((140, 140, 140), (230, 134, 46), (123, 79, 179), (42, 157, 143), (194, 24, 91), (21, 101, 192))
OBSTACLE = (90, 90, 90)
GROUNDED = (200, 40, 40)
AIRBORNE = (40, 170, 60)
ROBOT = (31, 119, 180)
SCAN = (120, 180, 255, 90)
FOV_G = (120, 180, 255, 160)
FOV_S = (255, 170, 40, 200)


def _closed(poly: Any) -> np.ndarray:
    p = np.asarray(poly, dtype=float)
    return np.vstack([p, p[:1]])


class WorldViz:
    """Buffers the world's per-tick state and writes it in columns. ``rec`` may be a NullRecording."""

    def __init__(self, rec: Any, scenario: Scenario, flush_every: int = 50, fov_every: int = 10):
        self.rec = rec
        self.sc = scenario
        self.flush_every = max(1, flush_every)
        self.fov_every = max(1, fov_every)
        self.n = len(scenario.starts)
        self.calls = 0
        self._k: list[int] = []
        self._t: list[float] = []
        self._poses: list[np.ndarray] = []
        self._ranges: list[np.ndarray] = []
        self._angles = np.zeros(0)
        self._fov_k: list[int] = []
        self._fov_t: list[float] = []
        self._fov_poses: list[np.ndarray] = []
        self._meas: list[tuple[int, float, np.ndarray]] = []
        self._g_local = fovmod.wide_fov_outline(scenario.wide.range, scenario.wide.fov)
        bands = sorted({t.z_range for t in scenario.targets})
        self._s_local = [rf.polygon_local for rf in (fovmod.reduced_fov(scenario.accurate, b) for b in bands)
                         if not rf.empty]
        # G's outline and each band's closed reduced-FOV polygon, padded to one length (the last vertex
        # repeated) so that one numpy array carries them all
        outlines = [self._g_local] + [np.vstack([q, q[:1]]) for q in self._s_local]
        m = max(len(o) for o in outlines)
        self._outlines = [np.vstack([o, np.repeat(o[-1:], m - len(o), axis=0)]) for o in outlines]
        self.rr = getattr(rec, "rr", RR)  # the stream's archetypes (captured: runtime/capture.py)

    # ------------------------------------------------------------------ static scene and truth
    def static(self) -> None:
        if not self.rec:
            return
        rr = self.rr
        sc = self.sc
        w, h = sc.world.size
        self.rec.log("world/map", rr.LineStrips2D([[[0, 0], [w, 0], [w, h], [0, h], [0, 0]]],
                                                  colors=[(0, 0, 0)], radii=[0.08]), static=True)
        if sc.obstacles:
            self.rec.log("world/obstacles", rr.LineStrips2D(
                [_closed(o.polygon) for o in sc.obstacles], colors=[OBSTACLE], radii=[0.06],
                labels=[f"o{o.id}" for o in sc.obstacles]), static=True)
        if sc.targets:
            self.rec.log("world/targets", rr.LineStrips2D(
                [_closed(t.polygon) for t in sc.targets],
                colors=[GROUNDED if t.grounded else AIRBORNE for t in sc.targets], radii=[0.05],
                labels=[f"t{t.id} z{t.z_range[0]:g}–{t.z_range[1]:g}" for t in sc.targets]), static=True)
        self.calls += 3

    def truth_static(self, conditions: dict[int, int]) -> None:
        """``truth/targets``: each target filled in its true class's colour, labelled class and λ."""
        if not self.rec or not self.sc.targets:
            return
        rr = self.rr
        sm = self.sc.sensor_model
        cls = [int(t.true_class or 0) for t in self.sc.targets]
        self.rec.log("truth/targets", rr.LineStrips2D(
            [_closed(t.polygon) for t in self.sc.targets],
            colors=[CLASS_COLOURS[c % len(CLASS_COLOURS)] for c in cls], radii=[0.12],
            labels=[f"t{t.id}: {sm.classes[c]} ({sm.conditions[conditions.get(t.id, 0)]})"
                    for t, c in zip(self.sc.targets, cls, strict=True)]), static=True)
        self.calls += 1

    def truth(self, truth: Truth) -> None:
        """End of run: the collision counts and distances as a TextLog under ``truth/``."""
        if not self.rec:
            return
        rr = self.rr
        dist = ", ".join(f"{r.id}: {r.distance:.1f} m" for r in truth.robots)
        self.rec.log("truth/summary", rr.TextLog(
            f"k={truth.k} collisions {dict(truth.collisions)}; distance {dist}; "
            f"measurements wide {truth.measurements_wide}, accurate {truth.measurements_accurate}; "
            f"ignored commands {truth.ignored_commands}", level="INFO"))
        self.calls += 1

    def event(self, k: int, t: float, text: str, level: str = "INFO") -> None:
        """A line in the ``events`` TextLog at tick k (rare: agents lost or joined, holds)."""
        if not self.rec:
            return
        set_time(self.rec, k, t)
        self.rec.log("events", self.rr.TextLog(f"world: {text}", level=level))
        self.calls += 1

    # ------------------------------------------------------------------ per tick
    def tick(self, k: int, t: float, poses: np.ndarray, ranges: np.ndarray | None, robots: np.ndarray | None,
             angles: np.ndarray, measurements: list[Measurement]) -> None:
        """Buffer tick k: poses (N, 3) of every robot; ranges (A, n) of the sensing robots."""
        if not self.rec:
            return
        self._k.append(int(k))
        self._t.append(float(t))
        self._poses.append(np.array(poses, dtype=float))
        rg = np.full((self.n, len(angles)), np.nan)  # NaN: the robot did not sense (zero-length rays)
        if ranges is not None and robots is not None and len(robots):
            rg[robots] = ranges
        self._ranges.append(rg)
        self._angles = angles
        if k % self.fov_every == 0:
            self._fov_k.append(int(k))
            self._fov_t.append(float(t))
            self._fov_poses.append(np.array(poses, dtype=float))
        if measurements:
            xy = np.array([poses[m.robot, :2] for m in measurements], dtype=np.float32)
            self._meas.append((int(k), float(t), xy))
        if len(self._k) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write the buffered ticks: per entity one ``columns`` + ``send_columns`` (numpy fast paths)."""
        if not self.rec or not self._k:
            return
        rr = self.rr
        idx = [rr.TimeColumn(TICK, sequence=self._k), rr.TimeColumn(SIM_TIME, duration=self._t)]
        poses64 = np.stack(self._poses)  # (T, N, 3)
        poses = poses64.astype(np.float32)
        ends = _ray_ends(poses64, np.stack(self._ranges), self._angles)  # (T, N, n, 2)
        length = 2.0 * self.sc.robots.radius
        T, n_rays = len(self._k), ends.shape[2]
        seg = np.empty((T, n_rays, 2, 2), dtype=np.float32)
        for i in range(self.n):
            xy = poses[:, i, :2]
            vec = np.stack([np.cos(poses[:, i, 2]), np.sin(poses[:, i, 2])], axis=1) * length
            self.rec.send_columns(f"world/robots/{i}", indexes=idx,
                                  columns=rr.Arrows2D.columns(origins=xy, vectors=vec))
            seg[:, :, 0, :] = xy[:, None, :]
            seg[:, :, 1, :] = ends[:, i]  # a robot that did not sense this tick: zero-length rays
            self.rec.send_columns(f"world/scan/{i}", indexes=idx, columns=rr.LineStrips2D.columns(
                strips=seg.reshape(-1, 2, 2)).partition(np.full(T, n_rays)))
        self.calls += 2 * self.n
        if self._fov_k:
            fidx = [rr.TimeColumn(TICK, sequence=self._fov_k), rr.TimeColumn(SIM_TIME, duration=self._fov_t)]
            fp = np.stack(self._fov_poses)  # (F, N, 3)
            per = len(self._outlines)
            for i in range(self.n):
                strips = np.stack([_place(fp[:, i], o) for o in self._outlines], axis=1)  # (F, per, m, 2)
                self.rec.send_columns(f"world/fov/{i}", indexes=fidx, columns=rr.LineStrips2D.columns(
                    strips=strips.reshape(-1, strips.shape[2], 2)).partition(np.full(len(self._fov_k), per)))
            self.calls += self.n
        if self._meas:
            midx = [rr.TimeColumn(TICK, sequence=[m[0] for m in self._meas]),
                    rr.TimeColumn(SIM_TIME, duration=[m[1] for m in self._meas])]
            pts = np.vstack([m[2] for m in self._meas])
            self.rec.send_columns("world/measurements", indexes=midx, columns=rr.Points2D.columns(
                positions=pts).partition([len(m[2]) for m in self._meas]))
            self.calls += 1
        self._k, self._t, self._poses, self._ranges = [], [], [], []
        self._fov_k, self._fov_t, self._fov_poses, self._meas = [], [], [], []


def _ray_ends(poses: np.ndarray, ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The end of every ray, (T, N, n, 2) float32, from poses (T, N, 3) and ranges (T, N, n) (NaN: the
    robot did not sense; its rays end where it stands). Computed for all buffered ticks at once."""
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

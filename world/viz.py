"""What the world records (runtime/records.py); the recorder draws it (recorder/render.py).

- once: a :class:`WorldScene` (workspace, obstacles, targets, the range fan's angles, the FOV
  outlines in the robot frame) and a :class:`TruthScene` (every target's true class and λ);
- per tick: a :class:`WorldFrame` (poses, the sensing robots' ranges, where measurements were taken),
  buffered and written every ``flush_every`` ticks with one write;
- rare: an :class:`Event` (an agent lost or joined, a barrier that held commands, a collision),
  written at once;
- end of run: the :class:`runtime.messages.Truth` itself.

Nothing here depends on how the recording looks. With a disabled recording (falsy ``rec``) every
call returns at once.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hysense.runtime import fov as fovmod
from hysense.runtime.messages import Measurement, ObstacleInfo, Truth
from hysense.runtime.records import Event, Level, SceneTarget, TruthScene, TruthTarget, WorldFrame, WorldScene
from hysense.runtime.scenario import Scenario
from hysense.world.sensors import fan_angles

if TYPE_CHECKING:
    from hysense.world.sim import WorldSim


def _points(poly: Any) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in np.asarray(poly, dtype=float)[:, :2]]


class WorldViz:
    """Records the world's scene, frames and events to ``rec`` (a RecordStream or a NullRecording)."""

    def __init__(self, rec: Any, scenario: Scenario, flush_every: int = 50, fov_every: int = 10):
        self.rec = rec
        self.sc = scenario
        self.flush_every = max(1, flush_every)
        self.fov_every = max(1, fov_every)
        self.n = len(scenario.starts)
        self.calls = 0
        self._frames: list[WorldFrame] = []

    def _outlines(self) -> list[list[tuple[float, float]]]:
        """G's outline and each target band's closed reduced-FOV polygon, robot frame."""
        sc = self.sc
        out = [_points(fovmod.wide_fov_outline(sc.wide.range, sc.wide.fov))]
        for band in sorted({t.z_range for t in sc.targets}):
            rf = fovmod.reduced_fov(sc.accurate, band)
            if not rf.empty:
                q = np.asarray(rf.polygon_local, dtype=float)
                out.append(_points(np.vstack([q, q[:1]])))
        return out

    # ------------------------------------------------------------------ static scene and truth
    def static(self) -> None:
        if not self.rec:
            return
        sc = self.sc
        self.rec.write(WorldScene(
            size=(float(sc.world.size[0]), float(sc.world.size[1])), robots=self.n,
            robot_radius=float(sc.robots.radius),
            obstacles=[ObstacleInfo(o.id, _points(o.polygon)) for o in sc.obstacles],
            targets=[SceneTarget(t.id, _points(t.polygon), (float(t.z_range[0]), float(t.z_range[1])),
                                 bool(t.grounded)) for t in sc.targets],
            scan_angles=[float(a) for a in fan_angles(sc.wide)], fov_outlines=self._outlines(),
            fov_every=self.fov_every))
        self.calls += 1

    def truth_static(self, conditions: dict[int, int]) -> None:
        """Every target's true class and condition λ."""
        if not self.rec or not self.sc.targets:
            return
        sm = self.sc.sensor_model
        rows = []
        for t in self.sc.targets:
            c, lam = int(t.true_class or 0), conditions.get(t.id, 0)
            rows.append(TruthTarget(t.id, _points(t.polygon), c, sm.classes[c], sm.conditions[lam]))
        self.rec.write(TruthScene(rows))
        self.calls += 1

    def truth(self, truth: Truth) -> None:
        """End of run: the truth the launcher scores with (collisions, distances, measurements)."""
        if not self.rec:
            return
        self.flush()
        self.rec.write(truth)
        self.calls += 1

    def event(self, k: int, t: float, text: str, level: Level = "INFO") -> None:
        """A line of the event log at tick k (rare: agents lost or joined, holds, collisions)."""
        if not self.rec:
            return
        self.rec.write(Event.of(k, t, f"world: {text}", level))
        self.calls += 1

    # ------------------------------------------------------------------ per tick
    def sensed(self, k: int, sim: WorldSim, robots: Sequence[int], events: Iterable[tuple[Level, str]] = ()) -> None:
        """Tick k as ``sim`` has just sensed it for ``robots``, after ``events`` ((level, text) at k)."""
        if not self.rec:
            return
        for level, text in events:
            self.event(k, sim.t, text, level)
        res = sim.last
        self.tick(k, sim.t, sim.poses(), res.ranges if res else None, np.asarray(robots, dtype=np.int64),
                  sim.geom.angles, sim.last_measurements)

    def tick(self, k: int, t: float, poses: np.ndarray, ranges: np.ndarray | None, robots: np.ndarray | None,
             angles: np.ndarray, measurements: list[Measurement]) -> None:
        """Buffer tick k: poses (N, 3) of every robot; ranges (A, n) of the sensing robots ``robots``
        (the rays at ``angles``, as in the scene)."""
        if not self.rec:
            return
        p = np.asarray(poses, dtype=float)
        sensing = [] if ranges is None or robots is None else [int(r) for r in robots]
        rg = np.asarray(ranges, dtype=float).ravel().tolist() if sensing else []
        self._frames.append(WorldFrame(
            k=int(k), t=float(t), poses=[tuple(r) for r in p[:, :3].tolist()], sensing=sensing, ranges=rg,
            measured=[(float(p[m.robot, 0]), float(p[m.robot, 1])) for m in measurements]))
        if len(self._frames) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write the buffered frames with one write."""
        if not self._frames:
            return
        frames, self._frames = self._frames, []
        if self.rec:
            self.rec.write_all(frames)
            self.calls += 1

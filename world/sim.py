"""``WorldSim``: physics, sensors and the sensor model of one scenario, stepped tick by tick (pure:
no bus, no rerun — the process shell in world/node.py wires it to Zenoh).

Tick k covers sim time [k·dt, (k+1)·dt): ``sense()`` returns the observations at t = k·dt, then
``step(commands)`` applies Command k (held per robot until the next one: zero-order hold) and
advances the physics by dt in ``world.substeps`` steps, to tick k+1.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections.abc import Collection, Iterable, Mapping

import numpy as np

from hysense.runtime.messages import Measurement, Neighbor, Observation, ObstacleInfo, RobotTruth, TargetInfo, Truth
from hysense.runtime.scenario import Scenario
from hysense.runtime.sensor_model import SensorModel
from hysense.world.model import MeasurementModel
from hysense.world.physics import PAIR_TYPES, Physics
from hysense.world.sensors import Geometry, SenseResult

TIME_MARGIN = 5.0  # s of sim time past world.time_limit that the world ticks on without a Done


def watchdog(k: int, newest: Mapping[int, tuple[int, float, float]], timeout_ticks: int
             ) -> tuple[dict[int, tuple[float, float]], list[int]]:
    """The robots' command watchdog at tick ``k``: ``newest`` maps a robot to its newest command
    (k_cmd, v, w), computed on Observation k_cmd. A command more than ``timeout_ticks`` ticks old is
    replaced by a stop (0, 0), which the low-level controller follows under its acceleration limits,
    so an agent that lags (realtime on a loaded machine) or hangs never leaves its robot driving
    blind. Returns the commands to apply and the robots stopped, in robot order."""
    cmds: dict[int, tuple[float, float]] = {}
    stopped: list[int] = []
    for r in sorted(newest):
        kc, v, w = newest[r]
        if k - kc > timeout_ticks:
            cmds[r] = (0.0, 0.0)
            stopped.append(r)
        else:
            cmds[r] = (v, w)
    return cmds, stopped


def drive(k: int, newest: Mapping[int, tuple[int, float, float]], timeout_ticks: int, live: Collection[int],
          n: int) -> tuple[dict[int, tuple[float, float]], list[int]]:
    """The (v, w) tick ``k`` applies to each of robots 0 … n−1: its newest command through the
    :func:`watchdog`, and a stop for a robot whose agent is gone (not in ``live``: it stays in the
    world as an obstacle) or has sent nothing yet. Also the live robots the watchdog stopped."""
    cmds, stopped = watchdog(k, newest, timeout_ticks)
    for r in range(n):
        if r not in live or r not in cmds:
            cmds[r] = (0.0, 0.0)
    return cmds, [r for r in stopped if r in live]  # (one whose agent is gone stops anyway)


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """What the truth reports, as it stood when observation k was taken."""

    k: int
    t: float
    trajectory_hash: str  # over the poses of ticks 0..k
    distance: np.ndarray  # (N,) m
    robot_counts: np.ndarray  # (N, pair types)
    pair_counts: np.ndarray  # (pair types,)
    measurements: tuple[int, int]  # wide, accurate (those of observation k included)


class WorldSim:
    """The simulated world of one scenario. Robots are 0…N−1 in ``scenario.starts`` order."""

    def __init__(self, scenario: Scenario, redeliver: bool = False):
        if scenario.public_view:
            raise ValueError("the world needs the full scenario (with truth), not its public view")
        self.scenario = scenario
        self.dt = float(scenario.world.dt)
        self.substeps = int(scenario.world.substeps)
        self.n = len(scenario.starts)
        self.timeout_ticks = max(1, round(scenario.world.command_timeout / self.dt))  # the watchdog's, in ticks
        self.t_end = float(scenario.world.time_limit) + TIME_MARGIN  # past it the world stops ticking on its own
        self.physics = Physics(scenario)
        self.geom = Geometry(scenario)
        self.model = MeasurementModel(
            SensorModel.from_cfg(scenario.sensor_model), scenario.seed,
            scenario.true_classes(),
            {"wide": scenario.wide.interval, "accurate": scenario.accurate.interval},
            {t.id: int(t.condition) for t in scenario.targets if t.condition is not None},
            scenario.accurate.min_baseline, scenario.wide.min_baseline)
        self.k = 0
        self.v_cmd = np.zeros(self.n)
        self.w_cmd = np.zeros(self.n)
        self._hash = hashlib.sha256()
        self._hash_poses()
        n_o = len(scenario.obstacles)
        self.infos: list[ObstacleInfo | TargetInfo] = [
            *(ObstacleInfo(o.id, [(p[0], p[1]) for p in o.polygon]) for o in scenario.obstacles),
            *(TargetInfo(t.id, [(p[0], p[1]) for p in t.polygon], (t.z_range[0], t.z_range[1]))
              for t in scenario.targets)]
        self._is_target = [False] * n_o + [True] * len(scenario.targets)
        self._angles32 = self.geom.angles.astype(np.float32)
        self.last: SenseResult | None = None
        self.last_measurements: list[Measurement] = []
        # a truth snapshot of every sensed tick: a Done can name any tick (a coordinator restarted late
        # catches up from the earliest report it holds while the world goes on; its Done can be tens of
        # ticks behind). About 8·N + 200 bytes a tick: collision counts are shared while unchanged.
        self._snapshots: dict[int, Snapshot] = {}
        # redeliver: each robot's measurements go out again in its next observations until a command
        # computed on them acknowledges them (``ack``), so that a measurement whose agent died before
        # logging it reaches the robot's next incarnation instead of being lost with the process
        self.redeliver = redeliver
        self._unacked: dict[int, dict[tuple[int, int], Measurement]] = {}
        self._ack_lock = threading.Lock()  # ack() is called from the bus's threads

    @property
    def t(self) -> float:
        return self.k * self.dt

    def _hash_poses(self) -> None:
        self._hash.update(np.round(self.physics.poses(), 9).astype("<f8").tobytes())

    # ------------------------------------------------------------------ stepping
    def step(self, commands: Mapping[int, tuple[float, float]] | None = None) -> None:
        """Apply the commands given (others hold their last one) and advance one tick."""
        for r, (v, w) in (commands or {}).items():
            self.v_cmd[r] = v
            self.w_cmd[r] = w
        self.physics.set_commands(self.v_cmd, self.w_cmd)
        self.physics.step(self.dt, self.substeps)
        self.k += 1
        self._hash_poses()

    def poses(self) -> np.ndarray:
        return self.physics.poses()

    # ------------------------------------------------------------------ sensing
    def sense(self, robots: Iterable[int] | None = None) -> list[Observation]:
        """Observation k of each robot in ``robots`` (default: all), in robot order; draws their
        measurements (at most one per robot, target and sensor per interval)."""
        idx = np.arange(self.n) if robots is None else np.array(sorted(set(robots)), dtype=np.int64)
        poses = self.physics.poses()
        res = self.geom.sense(poses, idx)
        self.last = res
        vel = [tuple(v) for v in self.physics.velocities().tolist()]
        plist = [tuple(p) for p in poses.tolist()]
        k, t = self.k, self.t
        infos = self.infos
        is_t = self._is_target
        tid = self.geom.ids.tolist()
        det, det_cut = res.det_obj.tolist(), res.det_cut.tolist()
        mes, mes_cut = res.mes_obj.tolist(), res.mes_cut.tolist()
        nbs, nb_cut = res.nb_idx.tolist(), res.nb_cut.tolist()
        ranges = res.ranges.astype(np.float32)
        angles = self._angles32
        out: list[Observation] = []
        allm: list[Measurement] = []
        measure = self.model.measure
        for row, r in enumerate(idx.tolist()):
            d = det[det_cut[row]:det_cut[row + 1]]
            m_s = mes[mes_cut[row]:mes_cut[row + 1]]
            seen_o = [infos[j] for j in d if not is_t[j]]
            d_t = [j for j in d if is_t[j]]
            ms: list[Measurement] = []
            for j in d_t:
                m = measure(r, tid[j], "wide", k, t, plist[r])
                if m is not None:
                    ms.append(m)
            for j in m_s:
                m = measure(r, tid[j], "accurate", k, t, plist[r])
                if m is not None:
                    ms.append(m)
            if ms:
                allm.extend(ms)
            if self.redeliver:
                ms = self._with_unacked(r, ms)
            seen_t = sorted(set(d_t).union(m_s)) if m_s else d_t
            out.append(Observation(
                k=k, t=t, robot=r, pose=plist[r], vel=vel[r],
                scan_angles=angles, scan_ranges=ranges[row],
                seen_obstacles=seen_o, seen_targets=[infos[j] for j in seen_t],
                measurements=ms, neighbors=[Neighbor(j, plist[j]) for j in nbs[nb_cut[row]:nb_cut[row + 1]]]))
        self.last_measurements = allm
        snap = self.snapshot()
        prev = self._snapshots.get(snap.k - 1)
        if prev is not None and np.array_equal(prev.pair_counts, snap.pair_counts) \
                and np.array_equal(prev.robot_counts, snap.robot_counts):
            snap = dataclasses.replace(snap, pair_counts=prev.pair_counts, robot_counts=prev.robot_counts)
        self._snapshots[snap.k] = snap
        return out

    def _with_unacked(self, r: int, ms: list[Measurement]) -> list[Measurement]:
        """``ms`` after robot ``r``'s measurements not acknowledged yet (oldest first); remembers ``ms``."""
        with self._ack_lock:
            pending = self._unacked.setdefault(r, {})
            out = [*pending.values(), *ms] if pending else ms
            for m in ms:
                pending[m.id] = m
        return out

    def ack(self, robot: int, k: int) -> None:
        """Robot ``robot``'s agent sent a command computed on observation ``k``: it holds (has logged)
        every measurement of its observations up to k, so they need not go out again."""
        with self._ack_lock:
            pending = self._unacked.get(robot)
            if pending:
                for mid in [i for i, m in pending.items() if m.k <= k]:
                    del pending[mid]

    def unacked(self, robot: int) -> int:
        """How many of ``robot``'s measurements are waiting for an acknowledgement."""
        with self._ack_lock:
            return len(self._unacked.get(robot, ()))

    def snapshot(self) -> Snapshot:
        ph = self.physics
        return Snapshot(self.k, self.t, self._hash.hexdigest(), ph.distance.copy(), ph.robot_counts.copy(),
                        ph.pair_counts.copy(), (self.model.counts["wide"], self.model.counts["accurate"]))

    # ------------------------------------------------------------------ truth
    def truth(self, ignored_commands: int = 0, at: int | None = None, watchdog_stops: int = 0,
              held_ticks: int = 0, gone: Iterable[int] = ()) -> Truth:
        """The end-of-run truth: classes, conditions, distances, collisions, trajectory hash.

        ``at``: as it stood when observation ``at`` was taken (the tick a ``Done`` names), if that
        tick was sensed; else (and by default) now. In lockstep the world may
        have stepped a tick or two past the coordinator's Done by the time it arrives (how far
        depends on timing); reporting the truth at the Done's tick keeps a run repeatable.

        ``gone``: the robots whose agent is not live now. The measurements up to the truth's tick that
        went to one of them and that no Command acknowledged are ``gone_holding``: its agent died or
        stopped before it logged them, and no incarnation came back for them (:meth:`ack`)."""
        snap = self._snapshots.get(at) if at is not None else None
        if snap is None:
            snap = self.snapshot()
        with self._ack_lock:
            holding = sorted((m.id[0], m.id[1], m.k) for r in set(gone) for m in self._unacked.get(r, {}).values()
                             if m.k <= snap.k)
        robots = [RobotTruth(i, float(snap.distance[i]), dict(zip(PAIR_TYPES, snap.robot_counts[i].tolist(),
                                                                   strict=True)))
                  for i in range(self.n)]
        return Truth(
            k=snap.k, t=snap.t,
            classes=self.scenario.true_classes(),
            conditions=dict(self.model.conditions), robots=robots,
            collisions=dict(zip(PAIR_TYPES, snap.pair_counts.tolist(), strict=True)),
            trajectory_hash=snap.trajectory_hash,
            measurements_wide=snap.measurements[0], measurements_accurate=snap.measurements[1],
            ignored_commands=int(ignored_commands), watchdog_stops=int(watchdog_stops), held_ticks=int(held_ticks),
            gone_holding=holding)

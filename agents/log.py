"""The agent's measurement log: every Measurement and every detection the robot reported, kept in
memory, persisted append-only and reloaded at start (no bus, no rerun here).

The file ``DIR/state/agent-{id}.msgpack`` is a stream of msgpack maps, each one a
``runtime.messages.AgentLog`` holding the items appended at that moment; reading it back merges them
all (runtime/agentlog.py reads it). A record cut short by a kill (the tail of the file) is ignored
and truncated away on reopening, so a restarted agent holds exactly what its predecessor wrote in
full. Bytes in the middle that do not decode are skipped up to the next whole record, said (how many
bytes, where) in the agent's log, and the damaged file is kept beside as ``agent-{id}.msgpack.corrupt``
while the agent goes on with a file of the whole records. Measurements are unique by id,
detections by (kind, id); adding one twice changes nothing. The log also holds the robot's pose of
every tick it acted on, unique by k, from which a restarted coordinator redraws its coverage grid.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

from hysense.runtime.agentlog import LogScan, scan_agent_log
from hysense.runtime.agentlog import log_path as agent_log_path
from hysense.runtime.messages import AgentLog, Measurement, ObstacleInfo, TargetInfo

log = logging.getLogger("hysense.agent.log")


def log_path(out_dir: str | Path, robot: int) -> Path:
    return agent_log_path(out_dir, robot)


class MeasurementLog:
    """What robot ``robot`` reported, optionally persisted to ``path``."""

    def __init__(self, robot: int, path: str | Path | None = None):
        self.robot = int(robot)
        self.path = Path(path) if path is not None else None
        self.measurements: dict[tuple[int, int], Measurement] = {}
        self.obstacles: dict[int, ObstacleInfo] = {}
        self.targets: dict[int, TargetInfo] = {}
        self.poses: dict[int, tuple[int, float, float, float]] = {}  # k → (k, x, y, θ)
        self.reloaded = 0  # items read back from the file at start
        self.dropped_tail = 0  # bytes of a cut-short last record that were discarded
        self.dropped_corrupt = 0  # bytes that did not decode, with whole records after them
        self.scan: LogScan | None = None  # what reading the file back found (runtime/agentlog.py)
        self._fh = None
        if self.path is not None:
            self._reload()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "ab")  # noqa: SIM115 - kept open for appends

    # ------------------------------------------------------------------ persistence

    def _reload(self) -> None:
        assert self.path is not None
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        scan = scan_agent_log(data)
        for rec in scan.records:
            if rec.robot != self.robot:  # another robot's file in our place: read nothing of it
                log.error("%s holds robot %d's records, not robot %d's: not reloaded", self.path, rec.robot,
                          self.robot)
                continue
            self._merge(rec.measurements, rec.obstacles, rec.targets)
            for p in rec.poses:
                self.poses[int(p[0])] = p
            self.reloaded += len(rec.measurements) + len(rec.obstacles) + len(rec.targets)
        self.scan = scan
        self.dropped_tail = scan.cut_tail
        self.dropped_corrupt = scan.corrupt_bytes
        if scan.corrupt:
            # keep the damaged file as evidence and go on with a file of whole records only
            keep = self.path.with_name(self.path.name + ".corrupt")
            os.replace(self.path, keep)
            tmp = self.path.with_name(self.path.name + ".tmp")
            with open(tmp, "wb") as fh:
                for a, b in scan.spans:
                    fh.write(data[a:b])
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
            log.error("%s: %d corrupt byte(s) in %d stretch(es) dropped (%s), %d record(s) read; the damaged "
                      "file is kept as %s", self.path, scan.corrupt_bytes, len(scan.corrupt),
                      ", ".join(f"{n} at offset {o}" for o, n in scan.corrupt[:5]), len(scan.records), keep.name)
        elif scan.cut_tail:
            with open(self.path, "r+b") as fh:
                fh.truncate(len(data) - scan.cut_tail)
            log.warning("%s: a cut last record (%d byte(s)) dropped, %d record(s) read", self.path,
                        scan.cut_tail, len(scan.records))

    def _merge(self, ms: Iterable[Measurement], obs: Iterable[ObstacleInfo], tgs: Iterable[TargetInfo]
               ) -> tuple[list[Measurement], list[ObstacleInfo], list[TargetInfo]]:
        new_m = [m for m in ms if m.id not in self.measurements]
        for m in new_m:
            self.measurements[m.id] = m
        new_o = [o for o in obs if o.id not in self.obstacles]
        for o in new_o:
            self.obstacles[o.id] = o
        new_t = [t for t in tgs if t.id not in self.targets]
        for t in new_t:
            self.targets[t.id] = t
        return new_m, new_o, new_t

    # ------------------------------------------------------------------ API

    def add(self, measurements: Iterable[Measurement] = (), obstacles: Iterable[ObstacleInfo] = (),
            targets: Iterable[TargetInfo] = (), incarnation: int = 0,
            pose: tuple[int, float, float, float] | None = None) -> int:
        """Add what was just reported (and the pose ``(k, x, y, θ)`` it was reported at); append the new
        items to the file (flushed). Returns how many items were new (poses not counted)."""
        new_m, new_o, new_t = self._merge(measurements, obstacles, targets)
        n = len(new_m) + len(new_o) + len(new_t)
        new_p = []
        if pose is not None and int(pose[0]) not in self.poses:
            p = (int(pose[0]), float(pose[1]), float(pose[2]), float(pose[3]))
            self.poses[p[0]] = p
            new_p.append(p)
        if (n or new_p) and self._fh is not None:
            rec = AgentLog(robot=self.robot, incarnation=int(incarnation), measurements=new_m, obstacles=new_o,
                           targets=new_t, poses=new_p)
            self._fh.write(rec.encode())
            self._fh.flush()
        return n

    def sync(self) -> None:
        """Make the appended records durable (fsync)."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def snapshot(self, incarnation: int = 0) -> AgentLog:
        """Everything, as the ``robot/{id}/log`` reply."""
        return AgentLog(robot=self.robot, incarnation=int(incarnation),
                        measurements=sorted(self.measurements.values(), key=lambda m: m.id),
                        obstacles=sorted(self.obstacles.values(), key=lambda o: o.id),
                        targets=sorted(self.targets.values(), key=lambda t: t.id),
                        poses=[self.poses[k] for k in sorted(self.poses)])

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __len__(self) -> int:
        return len(self.measurements)


class Resend:
    """What a new coordinator incarnation is re-sent: a snapshot of the log, ``chunk`` measurements per
    report (the detections go with the first one, at most ``chunk`` of each kind)."""

    def __init__(self, chunk: int):
        self.size = chunk
        self.queue: list[Measurement] = []
        self.det: tuple[list[ObstacleInfo], list[TargetInfo]] = ([], [])

    def start(self, snap: AgentLog) -> str:
        """Re-send all of ``snap``; what it holds, in words."""
        self.queue = list(snap.measurements)
        self.det = (list(snap.obstacles), list(snap.targets))
        return f"{len(snap.measurements)} measurements, {len(snap.obstacles)} obstacles, {len(snap.targets)} targets"

    def chunk(self) -> tuple[list[Measurement], list[ObstacleInfo], list[TargetInfo]]:
        """The items to add to the next report."""
        n = self.size
        out, self.queue = self.queue[:n], self.queue[n:]
        obs, tgs = self.det
        self.det = ([], [])
        return out, obs[:n], tgs[:n]

"""Recording records: what a node records, as data (DESIGN §9).

A node does not call Rerun. It writes *records*, frozen message types encoded by the bus's own
codec (:class:`runtime.messages.Message`: msgpack maps, validated on decode), to its capture file
(runtime/recording.py); the recorder (``recorder/``, the only package that imports rerun) turns each
record type into Rerun entities (``recorder/render.py``). A record says what happened (a robot's
pose at tick k, a belief that changed, a mode change); how it looks (colours, labels, which
archetype) is the recorder's.

Every record but :class:`Header` and the static scenes carries ``k`` (tick) and ``t`` (sim time,
s): the recorder puts it on the timelines ``tick`` and ``sim_time``. :data:`RECORD_TYPES` names
every type a capture file may hold (the world's end-of-run :class:`runtime.messages.Truth` among
them); the file names each record's type, so a reader refuses an unknown one by name.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Literal

from runtime.messages import MAX_STR, Message, ObstacleInfo, Point, Pose, Truth

BIG = {"max": 1 << 16}  # longer arrays than the bus allows (a world frame of many robots, a long trajectory)
Level = Literal["DEBUG", "INFO", "WARN", "ERROR"]


@dataclasses.dataclass(frozen=True, slots=True)
class Header(Message):
    """The first record of every capture file: who wrote it."""

    run: str
    role: str
    id: str
    incarnation: int
    pid: int
    host: str


# ---------------------------------------------------------------------------- world


@dataclasses.dataclass(frozen=True, slots=True)
class SceneTarget:
    id: int
    polygon: list[Point] = dataclasses.field(metadata={"max": 64})
    z_range: tuple[float, float]
    grounded: bool  # blocks robots (drawn as an obstacle) or airborne (robots pass under it)


@dataclasses.dataclass(frozen=True, slots=True)
class WorldScene(Message):
    """Static, once: the workspace, obstacles and targets, and what the frames need to be drawn."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    size: tuple[float, float]  # m, the workspace [0, w] × [0, h]
    robots: int
    robot_radius: float  # m
    obstacles: list[ObstacleInfo] = dataclasses.field(metadata=BIG)
    targets: list[SceneTarget] = dataclasses.field(metadata=BIG)
    scan_angles: list[float] = dataclasses.field(metadata=BIG)  # rad, robot frame: the range fan's rays
    fov_outlines: list[list[Point]] = dataclasses.field(metadata=BIG)  # robot frame: G, then each band's S
    fov_every: int  # the FOV outlines are drawn on the frames with k % fov_every == 0


@dataclasses.dataclass(frozen=True, slots=True)
class TruthTarget:
    id: int
    polygon: list[Point] = dataclasses.field(metadata={"max": 64})
    true_class: int
    class_name: str
    condition_name: str  # λ


@dataclasses.dataclass(frozen=True, slots=True)
class TruthScene(Message):
    """Static: every target's true class and condition (the viewer hides it by default)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    targets: list[TruthTarget] = dataclasses.field(metadata=BIG)


@dataclasses.dataclass(frozen=True, slots=True)
class WorldFrame(Message):
    """The world at tick k: every robot's pose, the range readings of the robots that sensed, and
    where a measurement was taken."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: int
    t: float
    poses: list[Pose] = dataclasses.field(metadata=BIG)  # robot i's (x, y, θ)
    sensing: list[int] = dataclasses.field(metadata=BIG)  # the robots that sensed this tick
    ranges: list[float] = dataclasses.field(metadata={"max": 1 << 22})  # m, len(sensing) × rays, row-major
    measured: list[Point] = dataclasses.field(metadata=BIG)  # the position of each measuring robot

    def check(self) -> str | None:
        if self.sensing and len(self.ranges) % len(self.sensing):
            return "ranges is not len(sensing) rows of equal length"
        return None


@dataclasses.dataclass(frozen=True, slots=True)
class Event(Message):
    """A line of the run's event log (detections, classifications, robots lost and joined, faults)."""

    k: int
    t: float
    text: list[str]  # the line, cut in pieces of at most MAX_STR characters (the codec's longest string)
    level: Level = "INFO"

    @classmethod
    def of(cls, k: int, t: float, text: str, level: Level = "INFO") -> Event:
        return cls(int(k), float(t), [text[i:i + MAX_STR] for i in range(0, len(text), MAX_STR)] or [""], level)

    @property
    def line(self) -> str:
        return "".join(self.text)


# ---------------------------------------------------------------------------- agents


@dataclasses.dataclass(frozen=True, slots=True)
class ModeChange(Message):
    """Robot ``robot``'s mode changed at tick k, or its automaton reported events."""

    k: int
    t: float
    robot: int
    mode: str  # explore, exploit, idle, or avoid (exploring or exploiting while avoiding)
    events: list[str]


@dataclasses.dataclass(frozen=True, slots=True)
class TreeUpdate(Message):
    """Robot ``robot``'s local tree was rebuilt at tick k: its milestones with their value R, the
    predicted paths to them, and the committed path."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: int
    t: float
    robot: int
    mode: str
    milestones: list[Point] = dataclasses.field(metadata=BIG)
    values: list[float | None] = dataclasses.field(metadata=BIG)  # R of each milestone; None: −inf (infeasible)
    feasible: list[bool] = dataclasses.field(metadata=BIG)
    branches: list[list[Point]] = dataclasses.field(metadata=BIG)  # the predicted path to each tree node
    path: list[Point] = dataclasses.field(metadata=BIG)  # the committed path (empty: none)


@dataclasses.dataclass(frozen=True, slots=True)
class AgentPose(Message):
    """Robot ``robot``'s position as its agent saw it at tick k, and its mode."""

    k: int
    t: float
    robot: int
    x: float
    y: float
    mode: str


@dataclasses.dataclass(frozen=True, slots=True)
class Trajectory(Message):
    """Robot ``robot``'s trajectory up to tick k (decimated by the agent)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: int
    t: float
    robot: int
    points: list[Point] = dataclasses.field(metadata=BIG)


# ---------------------------------------------------------------------------- coordinator


@dataclasses.dataclass(frozen=True, slots=True)
class BeliefRow(Message):
    """Target ``target``'s fused belief b_j(x) changed at tick k; with H(X_j) and V_j (bits)."""

    k: int
    t: float
    target: int
    belief: list[float]
    entropy: float
    value: float


@dataclasses.dataclass(frozen=True, slots=True)
class AssignLine:
    robot: int
    target: int
    start: Point  # the robot's position
    end: Point  # the target's centroid


@dataclasses.dataclass(frozen=True, slots=True)
class Assignments(Message):
    """The assignment at tick k, one line per (robot, target) pair; none: nothing is assigned."""

    k: int
    t: float
    lines: list[AssignLine] = dataclasses.field(metadata=BIG)


@dataclasses.dataclass(frozen=True, slots=True)
class Progress(Message):
    """A series point: targets classified by tick k and the team's distance so far (m)."""

    k: int
    t: float
    classified: int
    distance: float


RECORD_TYPES: tuple[type[Message], ...] = (
    Header, WorldScene, TruthScene, WorldFrame, Event, Truth,
    ModeChange, TreeUpdate, AgentPose, Trajectory,
    BeliefRow, Assignments, Progress,
)
BY_NAME: dict[str, type[Message]] = {c.__name__: c for c in RECORD_TYPES}

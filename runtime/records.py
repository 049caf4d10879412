"""Recording records: what a node records, as data.

A node does not call Rerun. It writes *records*, frozen message types encoded by the bus's own
codec (:class:`runtime.messages.Message`: msgpack maps, validated on decode), to its capture file
(runtime/recording.py); the recorder (``recorder/``, the only package that imports rerun) turns each
record type into Rerun entities (``recorder/render.py``). A record says what happened (a robot's
pose at tick k, a belief that changed, a mode change); how it looks (colours, labels, which
archetype) is the recorder's.

Every record but :class:`Header` and the static scenes carries ``k`` (tick) and, but for the
coverage grid, ``t`` (sim time, s): the recorder puts them on the timelines ``tick`` and
``sim_time``. :data:`RECORD_TYPES` names
every type a capture file may hold (the world's end-of-run :class:`runtime.messages.Truth` and the
coordinator's :class:`runtime.messages.Coverage` among them); the file names each record's type, so
a reader refuses an unknown one by name.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal, TypeVar

from msgspec import Meta

from hysense.runtime.codec import prepare
from hysense.runtime.messages import (
    MAX_STR,
    Coverage,
    Float,
    Int,
    Message,
    ObstacleInfo,
    Point,
    Polygon,
    Pose,
    Record,
    Seq,
    Str,
    Truth,
)

_T = TypeVar("_T")
Big = Annotated[list[_T], Meta(max_length=1 << 16)]  # longer than the bus allows (many robots, a long trajectory)
Level = Literal["DEBUG", "INFO", "WARN", "ERROR"]


class Header(Message, frozen=True):
    """The first record of every capture file: who wrote it."""

    run: Str
    role: Str
    id: Str
    incarnation: Int
    pid: Int
    host: Str


# ---------------------------------------------------------------------------- world


class SceneTarget(Record, frozen=True):
    id: Int
    polygon: Polygon
    z_range: tuple[Float, Float]
    grounded: bool  # blocks robots (drawn as an obstacle) or airborne (robots pass under it)


class WorldScene(Message, frozen=True):
    """Static, once: the workspace, obstacles and targets, and what the frames need to be drawn."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    size: tuple[Float, Float]  # m, the workspace [0, w] × [0, h]
    robots: Int
    robot_radius: Float  # m
    obstacles: Big[ObstacleInfo]
    targets: Big[SceneTarget]
    scan_angles: Big[Float]  # rad, robot frame: the range fan's rays
    fov_outlines: Big[Big[Point]]  # robot frame: G, then each band's S
    fov_every: Int  # the FOV outlines are drawn on the frames with k % fov_every == 0


class TruthTarget(Record, frozen=True):
    id: Int
    polygon: Polygon
    true_class: Int
    class_name: Str
    condition_name: Str  # λ


class TruthScene(Message, frozen=True):
    """Static: every target's true class and condition (the viewer hides it by default)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    targets: Big[TruthTarget]


class WorldFrame(Message, frozen=True):
    """The world at tick k: every robot's pose, the range readings of the robots that sensed, and
    where a measurement was taken."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: Int
    t: Float
    poses: Big[Pose]  # robot i's (x, y, θ)
    sensing: Big[Int]  # the robots that sensed this tick
    ranges: Annotated[list[Float], Meta(max_length=1 << 22)]  # m, len(sensing) × rays, row-major
    measured: Big[Point]  # the position of each measuring robot

    def __post_init__(self) -> None:
        if self.sensing and len(self.ranges) % len(self.sensing):
            raise ValueError("ranges is not len(sensing) rows of equal length")


class Event(Message, frozen=True):
    """A line of the run's event log (detections, classifications, robots lost and joined, faults)."""

    k: Int
    t: Float
    text: Seq[Str]  # the line, cut in pieces of at most MAX_STR characters (the codec's longest string)
    level: Level = "INFO"

    @classmethod
    def of(cls, k: int, t: float, text: str, level: Level = "INFO") -> Event:
        return cls(int(k), float(t), [text[i:i + MAX_STR] for i in range(0, len(text), MAX_STR)] or [""], level)

    @property
    def line(self) -> str:
        return "".join(self.text)


# ---------------------------------------------------------------------------- agents


class ModeChange(Message, frozen=True):
    """Robot ``robot``'s mode changed at tick k, or its automaton reported events."""

    k: Int
    t: Float
    robot: Int
    mode: Str  # explore, exploit, idle, or avoid (exploring or exploiting while avoiding)
    events: Seq[Str]


class TreeUpdate(Message, frozen=True):
    """Robot ``robot``'s local tree was rebuilt at tick k: its milestones with their value R, the
    predicted paths to them, and the committed path."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: Int
    t: Float
    robot: Int
    mode: Str
    milestones: Big[Point]
    values: Big[Float | None]  # R of each milestone; None: −inf (infeasible)
    feasible: Big[bool]
    branches: Big[Big[Point]]  # the predicted path to each tree node
    path: Big[Point]  # the committed path (empty: none)


class AgentPose(Message, frozen=True):
    """Robot ``robot``'s position as its agent saw it at tick k, and its mode."""

    k: Int
    t: Float
    robot: Int
    x: Float
    y: Float
    mode: Str


class Trajectory(Message, frozen=True):
    """Robot ``robot``'s trajectory up to tick k (decimated by the agent)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    k: Int
    t: Float
    robot: Int
    points: Big[Point]


# ---------------------------------------------------------------------------- coordinator


class BeliefRow(Message, frozen=True):
    """Target ``target``'s fused belief b_j(x) changed at tick k; with H(X_j) and V_j (bits)."""

    k: Int
    t: Float
    target: Int
    belief: Seq[Float]
    entropy: Float
    value: Float


class AssignLine(Record, frozen=True):
    robot: Int
    target: Int
    start: Point  # the robot's position
    end: Point  # the target's centroid


class Assignments(Message, frozen=True):
    """The assignment at tick k, one line per (robot, target) pair; none: nothing is assigned."""

    k: Int
    t: Float
    lines: Big[AssignLine]


class Progress(Message, frozen=True):
    """A series point: targets classified by tick k and the team's distance so far (m)."""

    k: Int
    t: Float
    classified: Int
    distance: Float


class ScorePoint(Record, frozen=True):
    """One row of a mission's score curve (launch/score.py): at tick k, the team's distance (m),
    targets confirmed (MAP class true, max b ≥ τ) and wrong (max b ≥ τ on a wrong class), the score
    confirmed − wrong_cost · wrong and the beliefs' summed entropy (bits)."""

    k: Int
    t: Float
    distance: Float
    confirmed: Int
    wrong: Int
    score: Float
    entropy: Float


class ScoreCurve(Message, frozen=True):
    """The launcher's, at the end of a run: the mission's score curve, joined with the world's truth."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    points: Big[ScorePoint]


RECORD_TYPES: tuple[type[Message], ...] = (
    Header, WorldScene, TruthScene, WorldFrame, Event, Truth, Coverage,
    ModeChange, TreeUpdate, AgentPose, Trajectory,
    BeliefRow, Assignments, Progress, ScoreCurve,
)
BY_NAME: dict[str, type[Message]] = {c.__name__: c for c in RECORD_TYPES}
prepare(*RECORD_TYPES)  # every decoder made before any thread decodes (runtime.codec.prepare)

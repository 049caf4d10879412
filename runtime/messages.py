"""The wire messages, declared once as frozen msgspec Structs (runtime/codec.py).

Each top-level message is a :class:`Message`: ``msg.encode() -> bytes`` and
``Cls.decode(payload, key="") -> Cls``, which validates everything the field types say and raises
:class:`MessageError` naming the key and the field path, e.g.
``hs/r1/robot/0/cmd: .v: expected a finite float, got nan``. Nested types are :class:`Record`\\ s.
A decoded message equals the one encoded: arrays decode as lists, fixed-length tuples as tuples.
docs/PROTOCOL.md documents the same schema for clients in other languages.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import msgspec
from msgspec import Meta

from hysense.runtime.codec import (
    F32,
    MAX_BYTES,
    MAX_LIST,
    MAX_STR,
    SCHEMA_VERSION,
    VERSION_KEY,
    Float,
    Index,
    Int,
    Map,
    Message,
    MessageError,
    Record,
    Seq,
    Str,
    decoder_of,
    prepare,
)

__all__ = [
    "F32", "MAX_BYTES", "MAX_LIST", "MAX_STR", "SCHEMA_VERSION", "VERSION_KEY", "ALL_MESSAGES", "Message",
    "MessageError", "Record", "decoder_of", "Sensor", "Mode", "Point", "Pose", "Polygon",
    "Coverage", "Tick", "ObstacleInfo", "TargetInfo", "Neighbor", "Measurement", "Observation", "Command", "Report",
    "PlanTarget", "Plan", "KnownMap", "Done", "Status", "Control", "AgentLog", "RobotTruth", "Truth", "CoordState",
]

Sensor = Literal["wide", "accurate"]
Mode = Literal["explore", "exploit", "avoid", "idle"]
Point = tuple[Float, Float]
Pose = tuple[Float, Float, Float]
Polygon = Annotated[list[Point], Meta(min_length=3, max_length=64)]  # convex, counter-clockwise


class Tick(Message, frozen=True):
    """``world/tick``: tick k covers sim time [t, t + dt)."""

    k: Int
    t: Float
    robots_live: Seq[Int]
    mode: Literal["lockstep", "realtime"] = "lockstep"


class ObstacleInfo(Record, frozen=True):
    id: Int
    polygon: Polygon


class TargetInfo(Record, frozen=True):
    id: Int
    polygon: Polygon
    z_range: tuple[Float, Float]

    def __post_init__(self) -> None:
        if self.z_range[0] > self.z_range[1]:
            raise ValueError("z_range must be [low, high]")


class Neighbor(Record, frozen=True):
    id: Int
    pose: Pose


class Measurement(Record, frozen=True):
    """One class measurement z of one target, by one robot's sensor, under condition λ (1).

    ``id`` = (robot, seq) is assigned by the world and unique for the whole run.
    """

    id: tuple[Int, Int]
    robot: Int
    target: Int
    sensor: Sensor
    z: Index
    condition: Index
    k: Int
    t: Float

    def __post_init__(self) -> None:
        if self.id[0] != self.robot:
            raise ValueError("id[0] must equal robot")


class Observation(Message, frozen=True):
    """``robot/{id}/obs``: what robot ``robot`` senses at tick k (world → agent)."""

    k: Int
    t: Float
    robot: Int
    pose: Pose
    vel: tuple[Float, Float]
    scan_angles: F32  # rad, robot frame, over the wide FOV
    scan_ranges: F32  # m, clipped to the range sensor's reach ("no reflex" = range)
    seen_obstacles: Seq[ObstacleInfo]
    seen_targets: Seq[TargetInfo]
    measurements: Seq[Measurement]
    neighbors: Seq[Neighbor]

    def __post_init__(self) -> None:
        if len(self.scan_angles) != len(self.scan_ranges):
            raise ValueError(f"scan_angles ({len(self.scan_angles)}) and scan_ranges "
                             f"({len(self.scan_ranges)}) differ in length")


class Command(Message, frozen=True):
    """``robot/{id}/cmd``: velocity reference for the low-level controller (agent → world)."""

    k: Int
    robot: Int
    incarnation: Int
    v: Float  # m/s
    w: Float  # rad/s


class Report(Message, frozen=True):
    """``robot/{id}/report``: what agent ``robot`` learnt at tick k (agent → coordinator)."""

    k: Int
    robot: Int
    incarnation: Int
    pose: Pose
    vel: tuple[Float, Float]
    mode: Mode
    distance: Float  # m travelled, by the agent's own odometry
    new_obstacles: Seq[ObstacleInfo]
    new_targets: Seq[TargetInfo]
    measurements: Seq[Measurement]
    goal: tuple[Float, Float] | None = None  # the milestone being approached, for the viewer


class PlanTarget(Record, frozen=True):
    id: Int
    polygon: Polygon
    z_range: tuple[Float, Float]
    belief: Seq[Float]
    value: Float  # V_j, bits
    entropy: Float  # H(X_j), bits
    classified: bool
    condition: Int | None  # λ_j once observed


class KnownMap(Message, frozen=True):
    """``coord/map``: every obstacle known to the team (prior and detected), latched."""

    version: Int
    obstacles: Seq[ObstacleInfo]


class Coverage(Message, frozen=True):
    """``coord/coverage``: the cells the team's wide FOV has seen (runtime/coverage.py), latched.

    ``rows[j]`` is row j (y index) run-length coded: lengths alternating unseen, seen, …, starting
    with unseen, adding up to ``nx``. ``goals``: each robot's current goal (the frontier it chose)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    version: Int
    k: Int
    cell: Float  # m
    nx: Index
    ny: Index
    rows: Annotated[list[Seq[Index]], Meta(max_length=65536)]
    goals: Map[Int, tuple[Float, Float]]

    def __post_init__(self) -> None:
        if len(self.rows) != self.ny:
            raise ValueError(f"{len(self.rows)} rows for ny = {self.ny}")
        for j, r in enumerate(self.rows):
            if sum(r) != self.nx:
                raise ValueError(f"row {j} does not add up to nx = {self.nx}")


class Plan(Message, frozen=True):
    """``coord/plan``: assignments and target beliefs (coordinator → agents, viewers), with the map and
    coverage grid it was made with when they changed."""

    k: Int
    version: Int
    incarnation: Int
    assignments: Map[Int, Seq[Int]]
    targets: Seq[PlanTarget]
    obstacles_version: Int
    robot_modes: Map[Int, Str]
    classified: Int
    goal: Int
    coverage_version: Int = 0  # the Coverage (coord/coverage) this plan was made with
    # what an agent needs with the plan, in the same message: the KnownMap (version =
    # obstacles_version) when it changed since the previous plan, and, exploring by frontier, the
    # Coverage (version = coverage_version) likewise; both in a coordinator's first plan and in
    # the first after an agent joined
    known_map: KnownMap | None = None
    coverage: Coverage | None = None


class Done(Message, frozen=True):
    """``coord/done``: the mission is over."""

    k: Int
    t: Float
    reason: Literal["goal", "time_limit", "shutdown", "budget"]
    classified: Int
    measured: Int = 0  # targets with at least one accurate measurement fused (the paper's stopping count)


class Status(Message, frozen=True):
    """``coord/status``: live metrics for the launcher's progress line."""

    k: Int
    t: Float
    classified: Int
    goal: Int
    distance: Float
    measurements_wide: Int
    measurements_accurate: Int
    detected: Int
    measured: Int = 0  # targets with at least one accurate measurement fused


class Control(Message, frozen=True):
    """``control``: launcher → all."""

    cmd: Literal["shutdown"]
    reason: Str = ""


class AgentLog(Message, frozen=True):
    """Reply of the ``robot/{id}/log`` queryable: everything agent ``robot`` ever reported."""

    MAX_SIZE: ClassVar[int] = 64 << 20

    robot: Int
    incarnation: Int
    measurements: Annotated[list[Measurement], Meta(max_length=200_000)]
    obstacles: Seq[ObstacleInfo]
    targets: Seq[TargetInfo]
    # (k, x, y, θ) of every tick it acted on: a restarted coordinator redraws the coverage grid from them
    poses: Annotated[list[tuple[Int, Float, Float, Float]], Meta(max_length=1_000_000)] = msgspec.field(
        default_factory=list)


class RobotTruth(Record, frozen=True):
    id: Int
    distance: Float
    collisions: Map[Str, Int]


class Truth(Message, frozen=True):
    """Reply of ``world/truth`` (end of run only)."""

    k: Int
    t: Float
    classes: Map[Int, Int]  # target id -> true class index
    conditions: Map[Int, Int]  # target id -> λ index
    robots: Seq[RobotTruth]
    collisions: Map[Str, Int]  # pair type -> count
    trajectory_hash: Str
    measurements_wide: Int
    measurements_accurate: Int
    ignored_commands: Int  # commands refused for a stale incarnation
    watchdog_stops: Int  # robot-ticks on which the command watchdog stopped a robot (its command was stale)
    held_ticks: Int = 0  # lockstep ticks stepped on held commands after the step timeout (not the seed's run)
    # (robot, seq, k) of each measurement taken up to k that went to a robot whose agent is gone when the
    # truth is asked, and that no Command acknowledged: it went with the agent (killed or stopped holding it)
    gone_holding: Annotated[list[tuple[Int, Int, Int]], Meta(max_length=1_000_000)] = msgspec.field(
        default_factory=list)


class CurveChange(Record, frozen=True):
    """One target's belief as it stood after a change: its MAP class, max_x b(x) and H(X) (bits)."""

    target: Int
    map_class: Index
    top: Float
    entropy: Float


class CurveRow(Record, frozen=True):
    """The beliefs that changed at tick k and the team's distance (m) then; the launcher joins the rows
    with the truth into the mission's curve of confirmed and wrong targets (launch/score.py)."""

    k: Int
    distance: Float
    changes: Seq[CurveChange]


class CoordState(Message, frozen=True):
    """Reply of ``coord/state``: what the coordinator has fused, for the end-of-run audit.

    ``fused`` lists every measurement id fused into the beliefs; ``refusion_error`` is the largest
    absolute difference between the incremental beliefs and a from-scratch fusion of those same
    measurements (0 when recovery rebuilt the state exactly); ``curve`` holds a row per tick at which
    some belief changed (the first row lists every target known then), and a last row at Done's k."""

    MAX_SIZE: ClassVar[int] = 64 << 20

    k: Int
    incarnation: Int
    fused: Annotated[list[tuple[Int, Int]], Meta(max_length=1_000_000)]
    beliefs: Map[Int, Seq[Float]]
    classified: Seq[Int]
    refusion_error: Float
    recovered_from: Int  # measurements pulled from agent logs at (re)start
    restarts_seen: Int
    curve: Annotated[list[CurveRow], Meta(max_length=1_000_000)]


ALL_MESSAGES: tuple[type[Message], ...] = (
    Tick, Observation, Command, Report, Plan, KnownMap, Done, Status, Control, AgentLog, Truth, CoordState,
    Coverage,
)
prepare(*ALL_MESSAGES)  # every decoder made before any thread decodes (runtime.codec.prepare)

"""hysense values → ROS 2 messages (rosbags message objects), shared by the bridge and the MCAP export.

Every function takes plain values (poses, arrays, polygons), not hysense messages, so that the live
bridge (bridge/node.py, from the bus) and the export (bridge/mcap_export.py, from the recording) write
the same messages for the same state. Frames: ``world`` is the fixed frame (the workspace, z up);
``robot{i}/base_link`` is robot i (x forward). Stamps are sim time (``/clock``: a ROS node reads them
with ``use_sim_time``). Topics (:data:`TOPICS`):

- ``/clock`` rosgraph_msgs/Clock, every tick;
- ``/tf`` tf2_msgs/TFMessage: world → robot{i}/base_link, one message for all robots;
- ``/robot{i}/odom`` nav_msgs/Odometry: pose in ``world``, twist (v, ω) in base_link, every tick;
- ``/robot{i}/scan`` sensor_msgs/LaserScan: the range fan over the wide FOV (ranges clipped to the
  sensor's reach: a ray that hit nothing reads ``range_max``), every tick the robot sensed;
- ``/robot{i}/goal`` geometry_msgs/PoseStamped: the milestone the robot is heading for, on change;
- ``/hysense/obstacles`` visualization_msgs/MarkerArray: one closed LINE_STRIP per obstacle, on change;
- ``/hysense/targets`` visualization_msgs/MarkerArray: per target an outline coloured by its MAP class
  (alpha = the posterior of that class) and a text ``T{id} {class} {p}`` (``*`` once classified);
- ``/map`` nav_msgs/OccupancyGrid: the known obstacles rasterised (bridge/grid.py), frame ``world``;
- ``/hysense/coverage`` nav_msgs/OccupancyGrid: the team's coverage grid (0 seen, −1 not yet);
- ``/hysense/events`` std_msgs/String: faults (processes lost or back), mode changes, the end;
- ``/rosout`` rcl_interfaces/Log: the same events with a level (rqt_console, ``ros2 topic echo /rosout``).
Inbound: ``/robot{i}/cmd_vel`` geometry_msgs/Twist (linear.x = v, angular.z = ω).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from hysense.bridge.wire import types

WORLD = "world"
CLOCK, TF, ODOM, SCAN, GOAL = "/clock", "/tf", "/robot{i}/odom", "/robot{i}/scan", "/robot{i}/goal"
OBSTACLES, TARGETS, EVENTS, CMD_VEL = "/hysense/obstacles", "/hysense/targets", "/hysense/events", "/robot{i}/cmd_vel"
MAP, COVERAGE, ROSOUT = "/map", "/hysense/coverage", "/rosout"
TOPICS: dict[str, str] = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    TF: "tf2_msgs/msg/TFMessage",
    ODOM: "nav_msgs/msg/Odometry",
    SCAN: "sensor_msgs/msg/LaserScan",
    GOAL: "geometry_msgs/msg/PoseStamped",
    OBSTACLES: "visualization_msgs/msg/MarkerArray",
    TARGETS: "visualization_msgs/msg/MarkerArray",
    EVENTS: "std_msgs/msg/String",
    MAP: "nav_msgs/msg/OccupancyGrid",
    COVERAGE: "nav_msgs/msg/OccupancyGrid",
    ROSOUT: "rcl_interfaces/msg/Log",
}
# rcl_interfaces/msg/Log levels
DEBUG, INFO, WARN, ERROR, FATAL = 10, 20, 30, 40, 50
INBOUND: dict[str, str] = {CMD_VEL: "geometry_msgs/msg/Twist"}
# the colours of the classes (as the recording's truth/targets: world/viz.py CLASS_COLOURS), 0..255
CLASS_COLOURS = ((140, 140, 140), (230, 134, 46), (123, 79, 179), (42, 157, 143), (194, 24, 91), (21, 101, 192))
OBSTACLE_COLOUR = (90, 90, 90)


def topic(template: str, robot: int | None = None) -> str:
    return template.format(i=robot) if "{i}" in template else template


def base_link(robot: int) -> str:
    return f"robot{robot}/base_link"


def _t() -> Any:
    return types()


def stamp(t: float) -> Any:
    ns = int(round(float(t) * 1e9))
    return _t()["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(t: float, frame: str) -> Any:
    return _t()["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)


def _quat(yaw: float) -> Any:
    return _t()["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _vec(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return _t()["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _pose(x: float, y: float, yaw: float) -> Any:
    T = _t()
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                                       orientation=_quat(float(yaw)))


def yaw_of(q: Any) -> float:
    """The heading of a planar quaternion (rotation about z)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def clock(t: float) -> Any:
    return _t()["rosgraph_msgs/msg/Clock"](clock=stamp(t))


def tf(t: float, poses: Iterable[tuple[int, Sequence[float]]]) -> Any:
    """world → robot{i}/base_link for each (i, (x, y, θ))."""
    T = _t()
    out = []
    for i, p in poses:
        tr = T["geometry_msgs/msg/Transform"](translation=_vec(p[0], p[1]), rotation=_quat(float(p[2])))
        out.append(T["geometry_msgs/msg/TransformStamped"](header=header(t, WORLD), child_frame_id=base_link(i),
                                                           transform=tr))
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


_COV = np.zeros(36, dtype=np.float64)


def odom(t: float, robot: int, pose: Sequence[float], vel: Sequence[float]) -> Any:
    T = _t()
    return T["nav_msgs/msg/Odometry"](
        header=header(t, WORLD), child_frame_id=base_link(robot),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(*pose[:3]), covariance=_COV),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(vel[0]), angular=_vec(0.0, 0.0, vel[1])), covariance=_COV))


def scan(t: float, robot: int, angles: np.ndarray, ranges: np.ndarray, range_max: float) -> Any:
    """The range fan: ``angles`` (robot frame, equally spaced, ascending) and ``ranges`` (m)."""
    a = np.asarray(angles, dtype=np.float32)
    n = len(a)
    inc = float(a[-1] - a[0]) / (n - 1) if n > 1 else 0.0
    return _t()["sensor_msgs/msg/LaserScan"](
        header=header(t, base_link(robot)), angle_min=float(a[0]) if n else 0.0,
        angle_max=float(a[-1]) if n else 0.0, angle_increment=inc, time_increment=0.0, scan_time=0.0,
        range_min=0.0, range_max=float(range_max), ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32))


def goal(t: float, xy: Sequence[float], yaw: float = 0.0) -> Any:
    return _t()["geometry_msgs/msg/PoseStamped"](header=header(t, WORLD), pose=_pose(xy[0], xy[1], yaw))


def twist(v: float, w: float) -> Any:
    return _t()["geometry_msgs/msg/Twist"](linear=_vec(v), angular=_vec(0.0, 0.0, w))


def _colour(rgb: Sequence[int], alpha: float = 1.0) -> Any:
    return _t()["std_msgs/msg/ColorRGBA"](r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=float(alpha))


def _marker(t: float, ns: str, mid: int, kind: int, points: Sequence[Sequence[float]], rgb: Sequence[int],
            alpha: float = 1.0, text: str = "", at: Sequence[float] = (0.0, 0.0), scale: float = 0.08) -> Any:
    T = _t()
    M = T["visualization_msgs/msg/Marker"]
    pts = [T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=0.0) for p in points]
    return M(header=header(t, WORLD), ns=ns, id=int(mid), type=kind, action=M.ADD, pose=_pose(at[0], at[1], 0.0),
             scale=_vec(scale, scale, scale if not text else 0.5), color=_colour(rgb, alpha),
             lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=pts,
             colors=[], texture_resource="",
             texture=T["sensor_msgs/msg/CompressedImage"](header=header(t, ""), format="", data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text=text, mesh_resource="",
             mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
             mesh_use_embedded_materials=False)


def _closed(polygon: Sequence[Sequence[float]]) -> list[Sequence[float]]:
    pts = list(polygon)
    return pts + pts[:1]


def obstacles(t: float, items: Iterable[tuple[int, Sequence[Sequence[float]]]]) -> Any:
    """One closed outline per (id, polygon)."""
    M = _t()["visualization_msgs/msg/Marker"]
    ms = [_marker(t, "obstacles", oid, M.LINE_STRIP, _closed(poly), OBSTACLE_COLOUR) for oid, poly in items]
    return _t()["visualization_msgs/msg/MarkerArray"](markers=ms)


def map_class(belief: Sequence[float]) -> tuple[int, float]:
    """(the MAP class index, its posterior) of a belief."""
    b = list(belief)
    c = max(range(len(b)), key=b.__getitem__) if b else 0
    return c, (float(b[c]) if b else 0.0)


def targets(t: float, items: Iterable[tuple[int, Sequence[Sequence[float]], Sequence[float], bool]],
            classes: Sequence[str]) -> Any:
    """Per (id, polygon, belief, classified): the outline in the MAP class's colour with alpha = its
    posterior (at least 0.25, to stay visible), and a text marker (id 2·j and 2·j + 1 in ``targets``)."""
    M = _t()["visualization_msgs/msg/Marker"]
    ms = []
    for tid, poly, belief, classified in items:
        c, p = map_class(belief)
        rgb = CLASS_COLOURS[c % len(CLASS_COLOURS)]
        name = classes[c] if c < len(classes) else str(c)
        cx = sum(float(q[0]) for q in poly) / max(len(poly), 1)
        cy = sum(float(q[1]) for q in poly) / max(len(poly), 1)
        ms.append(_marker(t, "targets", 2 * tid, M.LINE_STRIP, _closed(poly), rgb, max(p, 0.25), scale=0.12))
        ms.append(_marker(t, "targets", 2 * tid + 1, M.TEXT_VIEW_FACING, [], rgb, 1.0,
                          text=f"T{tid} {name} {p:.2f}{' *' if classified else ''}", at=(cx, cy)))
    return _t()["visualization_msgs/msg/MarkerArray"](markers=ms)


def event(text: str) -> Any:
    return _t()["std_msgs/msg/String"](data=str(text))


def occupancy_grid(t: float, data: np.ndarray, resolution: float) -> Any:
    """An OccupancyGrid of the int8 (ny, nx) ``data`` (row-major from the origin (0, 0) of ``world``,
    x fastest: bridge/grid.py), cells of ``resolution`` m."""
    T = _t()
    d = np.ascontiguousarray(data, dtype=np.int8)
    info = T["nav_msgs/msg/MapMetaData"](map_load_time=stamp(t), resolution=float(resolution), width=int(d.shape[1]),
                                         height=int(d.shape[0]), origin=_pose(0.0, 0.0, 0.0))
    return T["nav_msgs/msg/OccupancyGrid"](header=header(t, WORLD), info=info, data=d.ravel())


def log(t: float, level: int, name: str, text: str) -> Any:
    """A /rosout record: ``level`` one of DEBUG … FATAL, ``name`` the logger (e.g. ``hysense.coordinator``)."""
    return _t()["rcl_interfaces/msg/Log"](stamp=stamp(t), level=int(level), name=str(name), msg=str(text),
                                          file="", function="", line=0)

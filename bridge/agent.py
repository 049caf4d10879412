"""The agent of a robot driven from ROS 2 (``hysense run --agent ros2:I``): docs/PROTOCOL.md §5.

The bridge process holds the token ``alive/agent/{I}/{incarnation}`` (its bus is the agent's) and,
for every Observation k of robot I, puts Command k and then Report k at once, on the Zenoh thread
that brought the observation: the command is the newest Twist from ``/robot{I}/cmd_vel`` (v =
linear.x, ω = angular.z, clipped to robots.v_max and robots.w_max), or zero once that Twist is older
than ``world.command_timeout`` seconds of wall time (ROS nodes publish on the wall clock) or if none
came. The report carries the observation's pose and velocity, the distance driven, each obstacle and
target the first time it is seen, and every measurement, so the coordinator fuses what this robot
measures; ``robot/{I}/log`` serves all of it (AgentLog). The mode is ``explore`` while the robot is
driven and ``idle`` while its command is zero.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from hysense.runtime import keys
from hysense.runtime.bus import Bus
from hysense.runtime.messages import AgentLog, Command, Observation, Report
from hysense.runtime.scenario import Scenario
from hysense.runtime.sections import RobotsCfg, WorldCfg


class RosAgent:
    def __init__(self, bus: Bus, run: str, robot: int, incarnation: int, scenario: Scenario | None):
        self.bus = bus
        self.run = run
        self.robot = int(robot)
        self.incarnation = int(incarnation)
        robots = scenario.robots if scenario is not None else RobotsCfg()  # (without one: the defaults)
        self.v_max = float(robots.v_max)
        self.w_max = float(robots.w_max)
        self.hold = float((scenario.world if scenario is not None else WorldCfg()).command_timeout)
        self._lock = threading.Lock()
        self._twist: tuple[float, float, float] | None = None  # (v, w, wall time it came)
        self._last_k = -1
        self._last_xy: tuple[float, float] | None = None
        self.distance = 0.0
        self._seen_obstacles: set[int] = set()
        self._seen_targets: set[int] = set()
        self.log_measurements: list[Any] = []
        self.log_obstacles: list[Any] = []
        self.log_targets: list[Any] = []
        self.commands = 0
        self.driven = 0  # commands that were not zero
        self.twists = 0

    def start(self) -> None:
        self.bus.subscribe(keys.obs(self.run, self.robot), Observation, self.on_obs)
        self.bus.serve(keys.log(self.run, self.robot), self.serve_log)

    def on_twist(self, msg: Any) -> None:
        """A geometry_msgs/Twist from ``/robot{I}/cmd_vel``: non-finite values are ignored."""
        v, w = float(msg.linear.x), float(msg.angular.z)
        if not (math.isfinite(v) and math.isfinite(w)):
            return
        with self._lock:
            self._twist = (max(-self.v_max, min(self.v_max, v)), max(-self.w_max, min(self.w_max, w)),
                           time.monotonic())
            self.twists += 1

    def command(self) -> tuple[float, float]:
        with self._lock:
            tw = self._twist
        if tw is None or time.monotonic() - tw[2] > self.hold:
            return 0.0, 0.0
        return tw[0], tw[1]

    def on_obs(self, key: str, o: Observation) -> None:
        with self._lock:
            if o.k <= self._last_k:  # a duplicate or an old tick: the first one counts
                return
            self._last_k = o.k
        v, w = self.command()
        self.bus.put(keys.cmd(self.run, self.robot),
                     Command(k=o.k, robot=self.robot, incarnation=self.incarnation, v=v, w=w))
        self.commands += 1
        self.driven += (v, w) != (0.0, 0.0)
        x, y = float(o.pose[0]), float(o.pose[1])
        if self._last_xy is not None:
            self.distance += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)
        new_obs = [ob for ob in o.seen_obstacles if ob.id not in self._seen_obstacles]
        new_tg = [tg for tg in o.seen_targets if tg.id not in self._seen_targets]
        self._seen_obstacles.update(ob.id for ob in new_obs)
        self._seen_targets.update(tg.id for tg in new_tg)
        with self._lock:
            self.log_obstacles.extend(new_obs)
            self.log_targets.extend(new_tg)
            self.log_measurements.extend(o.measurements)
        self.bus.put(keys.report(self.run, self.robot), Report(
            k=o.k, robot=self.robot, incarnation=self.incarnation, pose=o.pose, vel=o.vel,
            mode="explore" if (v, w) != (0.0, 0.0) else "idle", distance=self.distance,
            new_obstacles=new_obs, new_targets=new_tg, measurements=list(o.measurements), goal=None))

    def serve_log(self) -> AgentLog:
        with self._lock:
            return AgentLog(robot=self.robot, incarnation=self.incarnation, measurements=list(self.log_measurements),
                            obstacles=list(self.log_obstacles), targets=list(self.log_targets))

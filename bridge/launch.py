"""The launcher's side of ``hysense run --ros2 [--ros-domain D] [--agent ros2:I]`` (launch/run.py calls this).

The bridge is one more supervised child of the run, never restarted: as an observer (``--ros2``) it is
``bridge/0``; as robot I's agent (``--agent ros2:I``, which implies ``--ros2``) it is ``agent/I``, so
that ``kill:agent:I`` faults, the end-of-run log query and the "every agent exited" check treat it as
that robot's agent. It never writes a recording (``--no-record``): the run's recording is the same
with or without it.
"""

from __future__ import annotations

from typing import Any


def parse_agent_spec(spec: str, robots: int) -> int:
    """``ros2:I`` → I; ValueError for anything else or a robot the run does not have."""
    kind, _, rest = spec.partition(":")
    if kind != "ros2" or not rest.isdigit():
        raise ValueError(f"--agent {spec}: expected ros2:I with I a robot id")
    i = int(rest)
    if not 0 <= i < robots:
        raise ValueError(f"--agent {spec}: the run has robots 0..{robots - 1}")
    return i


def start_bridge(m: Any) -> None:
    """Add and start the bridge child of Mission ``m`` (its options: ros_domain, ros2_agent)."""
    from hysense.launch.supervisor import RestartPolicy, python_module_argv

    robot = m.o.ros2_agent
    role, node_id = ("agent", str(robot)) if robot is not None else ("bridge", "0")
    extra = ["--ros-domain", str(m.o.ros_domain), "--rate", str(m.o.ros2_rate), "--no-record"]
    if robot is not None:
        extra += ["--agent", str(robot)]

    def argv(inc: int) -> list[str]:
        return python_module_argv("hysense.bridge", *m._common(role, node_id, inc), *extra)  # noqa: SLF001

    m.sup.start(m.sup.add(role, node_id, argv, RestartPolicy.parse("never")))

"""With a real ROS 2 (Jazzy or newer, rmw_zenoh_cpp): the run's topics in ``ros2 topic list -t``, an
odometry message from ``ros2 topic echo``, and ``/map`` to a TRANSIENT_LOCAL subscriber that joins after it
was published. Skipped where ``ros2`` is not on PATH (docs/ROS2.md)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

import tests.launchkit as lk

pytestmark = [pytest.mark.ros2, pytest.mark.e2e,
              pytest.mark.skipif(shutil.which("ros2") is None, reason="no ROS 2 here (ros2 is not on PATH)")]


def test_ros2_cli_sees_the_run(tmp_path: Path) -> None:
    from hysense.launch.run import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    conf = tmp_path / "session.json5"  # rmw_zenoh_cpp's session: a client of the run's router
    conf.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [ep]},
                                "scouting": {"multicast": {"enabled": False}}}))
    env = dict(os.environ, RMW_IMPLEMENTATION="rmw_zenoh_cpp", ZENOH_SESSION_CONFIG_URI=str(conf), ROS_DOMAIN_ID="0")
    proc, out, run_id = lk.start([lk.PAPER, "--robots", "2", "--seed", "2", "--listen", ep, "--ros2",
                                  "--realtime", "2", "--set", "world.time_limit=120"], tmp_path, "ros2live")
    try:
        topics = ""
        for _ in range(30):
            p = subprocess.run(["ros2", "topic", "list", "-t", "--no-daemon"], env=env, capture_output=True,
                               text=True, timeout=60)
            topics = p.stdout
            if "/robot0/odom" in topics:
                break
        assert "/robot0/odom [nav_msgs/msg/Odometry]" in topics, topics
        assert "/robot1/scan [sensor_msgs/msg/LaserScan]" in topics and "/clock [rosgraph_msgs/msg/Clock]" in topics
        echo = subprocess.run(["ros2", "topic", "echo", "/robot0/odom", "--once", "--no-daemon"], env=env,
                              capture_output=True, text=True, timeout=60)
        assert echo.returncode == 0 and "child_frame_id: robot0/base_link" in echo.stdout, echo.stderr
        latched = subprocess.run(["ros2", "topic", "echo", "/map", "--once", "--no-daemon", "--qos-durability",
                                  "transient_local", "--qos-reliability", "reliable", "--field", "info.width"],
                                 env=env, capture_output=True, text=True, timeout=60)
        assert latched.returncode == 0 and latched.stdout.split()[0] == "200", latched.stderr
    finally:
        lk.kill_tree(proc, run_id)

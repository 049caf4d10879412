"""End to end: a run with the ROS 2 bridge, watched and driven by a Zenoh client that speaks only the
rmw_zenoh wire (as a ROS 2 node with rmw_zenoh_cpp would), then exported as MCAP.

One run (2 robots, lockstep, 30 s of sim time) with ``--agent ros2:1``: robot 1 has no hysense agent;
the test session drives it with Twists on ``/robot1/cmd_vel`` computed from its ``/robot1/scan`` (ahead
when the way is clear, turning in place when not). The same session follows the run's own ``hs/`` keys
to check every ROS sample against the hysense message it came from.
"""

from __future__ import annotations

import collections
import json
import math
import queue
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import tests.launchkit as lk
from hysense.bridge import convert as cv
from hysense.bridge import wire

pytestmark = pytest.mark.e2e

_BY_DDS = {wire.dds_type(t): t for t in {**cv.TOPICS, **cv.INBOUND}.values()}


class RosClient:
    """A Zenoh client on the run's router: every ROS sample of domain 0, the run's hs/ messages, and a
    cmd_vel publisher of its own (with its MP token and attachments)."""

    def __init__(self, ep: str, run_id: str):
        import zenoh

        from hysense.runtime.messages import Observation, Plan, Report, decoder_of

        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.hs: dict[str, list[Any]] = collections.defaultdict(list)
        self.tokens: set[str] = set()
        self.session = None
        deadline = time.monotonic() + 30
        while self.session is None and time.monotonic() < deadline:
            try:
                cfg = zenoh.Config()
                cfg.insert_json5("mode", '"client"')
                cfg.insert_json5("connect/endpoints", f'["{ep}"]')
                cfg.insert_json5("scouting/multicast/enabled", "false")
                self.session = zenoh.open(cfg)
            except Exception:
                time.sleep(0.2)
        assert self.session is not None, "could not connect to the run's router"
        s = self.session
        decoders = {"obs": decoder_of(Observation), "plan": decoder_of(Plan), "report": decoder_of(Report)}

        def hs_cb(kind: str) -> Any:
            def f(sample: Any) -> None:
                msg = decoders[kind](sample.payload.to_bytes(), str(sample.key_expr))
                with self.lock:
                    self.hs[kind].append(msg)
            return f

        self.ents = [s.declare_subscriber("0/**", self._on_ros),
                     s.declare_subscriber(f"hs/{run_id}/robot/*/obs", hs_cb("obs")),
                     s.declare_subscriber(f"hs/{run_id}/robot/*/report", hs_cb("report")),
                     s.declare_subscriber(f"hs/{run_id}/coord/plan", hs_cb("plan")),
                     s.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True)]
        zid = str(s.info.zid())
        twist = cv.INBOUND[cv.CMD_VEL]
        token = wire.entity_token("MP", 0, zid, 0, 1, "teleop", "/robot1/cmd_vel", twist, wire.Qos(depth=10))
        self.ents += [s.liveliness().declare_token(wire.node_token(0, zid, 0, "teleop")),
                      s.liveliness().declare_token(token)]
        self.cmd_pub = s.declare_publisher(wire.data_key(0, "/robot1/cmd_vel", twist))
        self.gid = wire.gid_of(token)
        self.cmd_seq = 0
        self.twists_sent = 0
        self.outbox: queue.Queue[tuple[float, float] | None] = queue.Queue()
        self.teleop = threading.Thread(target=self._teleop, daemon=True)
        self.teleop.start()

    def _on_token(self, sample: Any) -> None:
        with self.lock:
            self.tokens.add(str(sample.key_expr))

    def _on_ros(self, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            self.samples.append((key, payload, att))
        if key.startswith("0/robot1/scan/"):  # the teleop: a Twist for every scan of robot 1
            scan = wire.from_cdr(payload, "sensor_msgs/msg/LaserScan")
            a = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
            front = float(np.min(scan.ranges[np.abs(a) < 0.6])) if np.any(np.abs(a) < 0.6) else 0.0
            self.outbox.put((0.6, 0.0) if front > 3.0 else (0.0, 1.0))

    def _teleop(self) -> None:
        """Publishes what the scans asked for (not on Zenoh's callback thread: a put there can wait on
        the session that an undeclare holds)."""
        while True:
            item = self.outbox.get()
            if item is None:
                return
            self.cmd_seq += 1
            self.cmd_pub.put(wire.to_cdr(cv.twist(*item), cv.INBOUND[cv.CMD_VEL]),
                             attachment=wire.attachment(self.cmd_seq, time.time_ns(), self.gid))
            self.twists_sent += 1

    def close(self) -> None:
        self.outbox.put(None)
        self.teleop.join(timeout=10)
        for e in self.ents:
            e.undeclare()
        self.cmd_pub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def ros_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[lk.Run, RosClient]:
    from hysense.launch.run import free_port

    tmp = tmp_path_factory.mktemp("ros2")
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc, out, run_id = lk.start([lk.PAPER, "--robots", "2", "--seed", "5", "--listen", ep, "--agent", "ros2:1",
                                  "--ros2-rate", "0", "--set", "world.time_limit=30"], tmp, "ros2")
    client = None
    try:
        client = RosClient(ep, run_id)
        r = lk.finish(proc, out, run_id, timeout=300)
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            lk.kill_tree(proc, run_id)
    lk.assert_no_orphans(r)
    return r, client  # type: ignore[return-value]


def test_ros_teleop_drives_robot_1_and_the_mission_ends_without_collision(ros_run: tuple[lk.Run, RosClient]) -> None:
    r, c = ros_run
    res = r.result
    assert res, r
    assert res["completed"] or "time limit" in res["reason"], res["reason"]
    assert res["collisions"] == 0, res["collisions_by_type"]
    roles = sorted((p["role"], p["id"]) for p in res["processes"])
    assert ("agent", "1") in roles and roles.count(("agent", "1")) == 1  # the bridge, not a hysense agent
    assert all(p["exit_code"] == 0 for p in res["processes"]), res["processes"]
    assert c.twists_sent > 50
    assert res["distance_per_robot"]["1"] > 2.0, res["distance_per_robot"]  # it drove
    assert res["lost_measurements"] == 0 and res["ignored_commands"] == 0
    assert "1" in res["distance_per_robot"] and res["watchdog_stops"] is not None


def test_every_sample_has_an_attachment_decodes_and_matches_its_hysense_message(
        ros_run: tuple[lk.Run, RosClient]) -> None:
    r, c = ros_run
    ours = [s for s in c.samples if "/cmd_vel/" not in s[0]]
    assert len(ours) > 500
    seqs: dict[bytes, list[int]] = collections.defaultdict(list)
    gid_of_key: dict[str, bytes] = {}
    decoded: dict[str, list[Any]] = collections.defaultdict(list)
    for key, payload, att in ours:
        assert att is not None and len(att) == 33, key
        seq, ts, gid = wire.parse_attachment(att)
        assert abs(ts - time.time_ns()) < 3600e9
        assert gid_of_key.setdefault(key, gid) == gid  # one publisher per key
        seqs[gid].append(seq)
        domain, *topic, dds, rihs = key.split("/")
        typename = _BY_DDS[dds]
        assert domain == "0" and rihs == wire.TYPE_HASHES[typename]
        decoded["/" + "/".join(topic)].append(wire.from_cdr(payload, typename))
    by_topic = {tuple(t.split("/")[9:11]): t for t in c.tokens if "/MP/" in t and "/hysense_bridge/" in t}
    for key, gid in gid_of_key.items():  # each publisher's GID is XXH3-128 of its own token (rmw_zenoh_cpp's)
        _d, *topic, dds, _h = key.split("/")
        assert gid == wire.gid_of(by_topic[("%" + "%".join(topic), dds)]), key
    for s in seqs.values():
        assert all(b > a for a, b in zip(s, s[1:], strict=False)), "sequence numbers must grow per publisher"
        assert s[0] >= 1
    obs = {(o.robot, round(o.t * 1e9)): o for o in c.hs["obs"]}
    for i in (0, 1):
        odoms = decoded[f"/robot{i}/odom"]
        assert len(odoms) >= 0.9 * sum(1 for o in c.hs["obs"] if o.robot == i) > 100
        for od in odoms:
            o = obs[(i, od.header.stamp.sec * 1_000_000_000 + od.header.stamp.nanosec)]
            p = od.pose.pose
            assert (p.position.x, p.position.y) == (o.pose[0], o.pose[1])
            assert math.isclose(math.remainder(cv.yaw_of(p.orientation) - o.pose[2], 2 * math.pi), 0, abs_tol=1e-9)
            assert (od.twist.twist.linear.x, od.twist.twist.angular.z) == tuple(o.vel)
        for sc in decoded[f"/robot{i}/scan"]:
            o = obs[(i, sc.header.stamp.sec * 1_000_000_000 + sc.header.stamp.nanosec)]
            assert np.array_equal(sc.ranges, np.asarray(o.scan_ranges))
            assert sc.angle_min == np.float32(o.scan_angles[0]) and sc.header.frame_id == f"robot{i}/base_link"
    for msg in decoded["/tf"]:  # one message a tick for every robot
        assert sorted(tr.child_frame_id for tr in msg.transforms) == ["robot0/base_link", "robot1/base_link"]
        for tr in msg.transforms:
            i = int(tr.child_frame_id.split("/")[0][5:])
            o = obs[(i, tr.header.stamp.sec * 1_000_000_000 + tr.header.stamp.nanosec)]
            assert (tr.transform.translation.x, tr.transform.translation.y) == (o.pose[0], o.pose[1])
    ticks = {round(o.t * 1e9) for o in c.hs["obs"]}
    assert {m.clock.sec * 1_000_000_000 + m.clock.nanosec for m in decoded["/clock"]} <= ticks
    goals = {(rep.robot, tuple(rep.goal)) for rep in c.hs["report"] if rep.goal is not None}
    for i in (0,):
        for g in decoded[f"/robot{i}/goal"]:
            assert (i, (g.pose.position.x, g.pose.position.y)) in goals
    assert decoded["/robot0/goal"], "robot 0's hysense agent heads for milestones"
    classes = ["clutter", "mine_a", "mine_b"]
    plans = {round(p.k * 0.1 * 1e9): p for p in c.hs["plan"]}
    assert decoded["/hysense/targets"]
    for ma in decoded["/hysense/targets"]:
        texts = [m for m in ma.markers if m.type == m.TEXT_VIEW_FACING]
        plan = plans[texts[0].header.stamp.sec * 1_000_000_000 + texts[0].header.stamp.nanosec]
        by_id = {t.id: t for t in plan.targets}
        for m in texts:
            pt = by_id[(m.id - 1) // 2]
            cls = int(np.argmax(pt.belief))
            assert m.text.startswith(f"T{pt.id} {classes[cls]} {max(pt.belief):.2f}")
    assert decoded["/hysense/obstacles"] and decoded["/hysense/events"]
    assert any("mode" in e.data for e in decoded["/hysense/events"])


def test_the_graph_shows_the_bridge_node_its_publishers_and_the_cmd_vel_subscription(
        ros_run: tuple[lk.Run, RosClient]) -> None:
    _, c = ros_run
    toks = c.tokens
    assert any(t.endswith("/NN/%/%/hysense_bridge") for t in toks), toks
    odom = wire.TYPE_HASHES["nav_msgs/msg/Odometry"]
    assert any(f"/MP/%/%/hysense_bridge/%robot0%odom/nav_msgs::msg::dds_::Odometry_/{odom}/" in t for t in toks)
    assert any("/MS/%/%/hysense_bridge/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/" in t for t in toks)
    # only topics that carry data: robot 1, driven from ROS, has no milestones, so no /robot1/goal
    assert not any("%robot1%goal" in t for t in toks) and any("%robot0%goal" in t for t in toks)


def test_the_export_opens_with_mcap_rosbags_and_rerun(ros_run: tuple[lk.Run, RosClient], tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    from hysense.launch.run import rerun_exe
    from hysense.recorder.inspect import inspect_rrd

    r, _ = ros_run
    out = tmp_path / "run.mcap"
    p = subprocess.run([*lk_cmd(), "export", "mcap", str(r.out), "-o", str(out)], cwd=lk.REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    ticks_recorded = inspect_rrd(r.out / "run.rrd")["entities"]["/world/robots/0"]
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        counts: collections.Counter[str] = collections.Counter(ch.topic for _s, ch, _m in reader.iter_messages())
    assert counts["/robot0/odom"] == counts["/robot1/odom"] == counts["/clock"] == ticks_recorded > 250
    assert counts["/tf"] == ticks_recorded  # one TFMessage a tick for both robots
    assert counts["/map"] == 1 and counts["/hysense/coverage"] >= 1 and counts["/rosout"] == counts["/hysense/events"]
    grids = []
    with Reader(out) as bag:
        n = 0
        for conn, _ts, raw in bag.messages():
            msg = wire.from_cdr(raw, conn.msgtype)
            if conn.topic == "/map":
                grids.append(msg)
            n += 1
        assert n == sum(counts.values()) and {c.topic for c in bag.connections} == set(counts)
    (m,) = grids  # /map: every obstacle of the world in occupied cells, the start poses not
    scen = json.loads((r.out / "scenario.json").read_text())
    res, data = m.info.resolution, np.asarray(m.data).reshape(m.info.height, m.info.width)
    assert m.header.frame_id == "world" and set(np.unique(data)) == {0, 100}
    for ob in scen["obstacles"]:
        poly = np.asarray(ob["polygon"], dtype=float)
        inner = [poly.mean(axis=0) + f * (q - poly.mean(axis=0)) for q in poly for f in (0.0, 0.5, 0.9)]
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):  # its outline and points inside
            for u in np.linspace(0, 1, 40):
                inner.append(a + u * (b - a))
        for x, y in inner:
            assert data[min(int(y // res), m.info.height - 1), min(int(x // res), m.info.width - 1)] == 100
    for x, y, _th in scen["robots"]["starts"]:
        assert data[int(y // res), int(x // res)] == 0
    insp = subprocess.run([*lk_cmd(), "inspect", str(out), "--json"], cwd=lk.REPO, capture_output=True,
                          text=True, timeout=60)
    assert insp.returncode == 0 and '"/robot1/odom"' in insp.stdout, insp.stderr
    exe = rerun_exe()
    assert exe, "rerun-sdk's CLI"
    conv = subprocess.run([exe, "mcap", "convert", str(out), "-o", str(tmp_path / "conv.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert conv.returncode == 0, conv.stderr[-2000:]
    converted = inspect_rrd(tmp_path / "conv.rrd")["entities"]  # every message became a row
    assert all(converted.get(t, 0) >= n for t, n in counts.items()), (converted, counts)


def lk_cmd() -> list[str]:
    import sys

    return [sys.executable, "-m", "hysense.launch"]

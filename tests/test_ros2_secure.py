"""The bridge under ``--secure``: its own credentials and rights (launch/secure.py ros_rules), a ROS 2
client's (``ros-0``), and the insider checks of a secure run still holding with the bridge in it."""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path
from typing import Any

import pytest

import tests.launchkit as lk
from hysense.bridge import convert as cv
from hysense.bridge import wire
from hysense.launch.secure import make_credentials, subjects, username

pytestmark = pytest.mark.e2e


def test_credentials_name_the_bridge_and_a_ros_client_only_with_ros2(tmp_path: Path) -> None:
    run = lk.unique_run_id("rossec")
    plain = make_credentials(tmp_path / "a", run, 2)
    assert not (plain / "bridge-0.json5").exists() and not (plain / "ros-0.json5").exists()
    d = make_credentials(tmp_path / "b", run, 2, ros_domain=3)
    assert {username(r, i) for r, i in subjects(2, ros2=True)} >= {"bridge-0", "ros-0"}
    acl = json.loads((d / "router-0.json5").read_text())["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    mine = {u: [rules[rid] for p in acl["policies"] if p["subjects"] == [u] for rid in p["rules"]]
            for u in ("bridge-0", "ros-0")}
    puts = {u: [e for r in rs if "put" in r["messages"] and r["flows"] == ["ingress"] for e in r["key_exprs"]]
            for u, rs in mine.items()}
    assert puts["ros-0"] == [] and sorted(puts["bridge-0"]) == ["3/**", "3/**/@adv/**"]
    hs = {u: [(r["flows"], r["messages"], e) for r in rs for e in r["key_exprs"] if e.startswith("hs/")]
          for u, rs in mine.items()}
    assert hs["ros-0"] == []  # the ROS client reads nothing of the run's own keys
    assert all(f == ["egress"] or m[0] in ("declare_subscriber", "declare_liveliness_subscriber", "query",
                                            "liveliness_query") for f, m, _ in hs["bridge-0"])  # it only reads hs/


def _client(cred: Path, ep: str) -> Any:
    import zenoh

    cfg = zenoh.Config.from_file(str(cred))
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", f'["{ep}"]')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)


def test_a_secure_run_with_the_bridge_publishes_to_a_ros_client_and_its_insiders_hold(tmp_path: Path) -> None:
    import zenoh.ext

    from hysense.launch.run import free_port

    ep = f"tls/127.0.0.1:{free_port()}"  # --secure listens with TLS only
    proc, out, run_id = lk.start([lk.PAPER, "--robots", "2", "--secure", "--ros2", "--listen", ep, "--no-record",
                                  "--set", "world.time_limit=40", "--realtime", "2",
                                  "--fault", "garbage:robot/*/cmd:100"], tmp_path, "rossec")
    lock = threading.Lock()
    got: dict[str, list[int]] = {}
    hs_seen: list[str] = []
    sess: list[Any] = []
    try:
        cred = out / "secure" / "ros-0.json5"
        deadline = time.monotonic() + 60
        while not cred.exists():
            assert time.monotonic() < deadline and proc.poll() is None, "no credentials for ros-0"
            time.sleep(0.1)
        time.sleep(3.0)  # the run is under way: /map is published before the client joins

        def on_ros(s: Any) -> None:
            seq, _ts, _gid = wire.parse_attachment(s.attachment.to_bytes())
            _domain, *topic, _dds, _rihs = str(s.key_expr).split("/")
            with lock:
                got.setdefault("/" + "/".join(topic), []).append(seq)

        a = _client(cred, ep)
        sess.append(a)
        ents = [a.declare_subscriber("0/**", on_ros),
                a.declare_subscriber(f"hs/{run_id}/**", lambda s: hs_seen.append(str(s.key_expr))),
                zenoh.ext.declare_advanced_subscriber(
                    a, wire.data_key(0, cv.MAP, cv.TOPICS[cv.MAP]), on_ros,
                    history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                    subscriber_detection=True)]
        b = _client(cred, ep)  # ros-0 again: it may put nothing, on ROS keys or hs/ keys
        sess.append(b)
        for _ in range(20):
            b.put("0/hysense/forged/std_msgs::msg::dds_::String_/x", b"forged",
                  attachment=wire.attachment(1, 0, bytes(16)))
            b.put(f"hs/{run_id}/robot/0/cmd", b"forged")
            time.sleep(0.05)
        r = lk.finish(proc, out, run_id, timeout=300)
        for e in ents:
            e.undeclare()
    finally:
        for s in sess:
            s.close()
        if proc.poll() is None:
            lk.kill_tree(proc, run_id)
    lk.assert_no_orphans(r)
    res = r.result
    assert res, r
    assert res["collisions"] == 0
    assert all(p["exit_code"] == 0 for p in res["processes"] if p["role"] != "rogue"), res["processes"]
    assert any(p["role"] == "bridge" for p in res["processes"])
    with lock:
        topics = dict(got)
    assert {"/clock", "/tf", "/robot0/odom", "/robot1/scan", "/map", "/rosout"} <= set(topics), sorted(topics)
    assert "/hysense/forged" not in topics  # ros-0's put was dropped at the router
    assert hs_seen == []  # ros-0 reads nothing of the run's own keys
    logs = {p.name: p.read_text(errors="replace") for p in (r.out / "logs").glob("*.log")}
    sent = re.search(r"rogue: sent (\d+) bad payloads", logs.get("rogue-0.log", ""))
    assert sent and int(sent.group(1)) > 0  # the insider fault ran, and its garbage (and ros-0's) reached no one:
    assert not any("rejected message" in text and "/cmd" in text for name, text in logs.items()
                   if name.startswith("world")), logs.get("world-0.log", "")[-2000:]

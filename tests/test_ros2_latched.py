"""End to end: what a ROS 2 subscriber that joins late gets (TRANSIENT_LOCAL), /map, /hysense/coverage
and /rosout, at the bridge's default rate.

One run (2 robots, ``prior.obstacles = "none"``: the map grows as the robots find obstacles, ``--realtime
2``). Client A follows every ROS sample from the start (and the run's ``coord/map``); client B joins 5 s
into the run with zenoh-ext AdvancedSubscribers asking for history, as rmw_zenoh_cpp's TRANSIENT_LOCAL
subscription does. A sample B gets whose sequence number A had already seen before B subscribed was
published before B existed: it came from the publisher's cache.
"""

from __future__ import annotations

import collections
import json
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

_BY_DDS = {wire.dds_type(t): t for t in cv.TOPICS.values()}
LATE = (cv.MAP, cv.OBSTACLES, cv.TARGETS, cv.ROSOUT)


def _session(ep: str) -> Any:
    import zenoh

    deadline = time.monotonic() + 30
    while True:
        try:
            cfg = zenoh.Config()
            cfg.insert_json5("mode", '"client"')
            cfg.insert_json5("connect/endpoints", f'["{ep}"]')
            cfg.insert_json5("scouting/multicast/enabled", "false")
            return zenoh.open(cfg)
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _topic(key: str) -> tuple[str, str]:
    _domain, *topic, dds, _rihs = key.split("/")
    return "/" + "/".join(topic), _BY_DDS[dds]


class Follower:
    """Every ROS sample (topic, sequence number, payload) in arrival order, and the run's KnownMaps."""

    def __init__(self, session: Any, run_id: str):
        from hysense.runtime.messages import KnownMap, decoder_of

        self.lock = threading.Lock()
        self.samples: list[tuple[str, int, bytes]] = []
        self.maps: list[Any] = []
        self.tokens: set[str] = set()
        dec = decoder_of(KnownMap)

        def on_ros(s: Any) -> None:
            seq, _ts, _gid = wire.parse_attachment(s.attachment.to_bytes())
            with self.lock:
                self.samples.append((_topic(str(s.key_expr))[0], seq, s.payload.to_bytes()))

        def on_map(s: Any) -> None:
            with self.lock:
                self.maps.append(dec(s.payload.to_bytes(), str(s.key_expr)))

        def on_token(s: Any) -> None:
            with self.lock:
                self.tokens.add(str(s.key_expr))

        self.ents = [session.declare_subscriber("0/**", on_ros),
                     session.declare_subscriber(f"hs/{run_id}/coord/map", on_map),
                     session.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)]

    def newest_seq(self) -> dict[str, int]:
        with self.lock:
            out: dict[str, int] = {}
            for topic, seq, _ in self.samples:
                out[topic] = max(out.get(topic, 0), seq)
            return out


@pytest.fixture(scope="module")
def late_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    import zenoh.ext

    from hysense.launch.run import free_port

    tmp = tmp_path_factory.mktemp("ros2late")
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc, out, run_id = lk.start([lk.PAPER, "--robots", "2", "--seed", "4", "--listen", ep, "--ros2",
                                  "--realtime", "2", "--set", "world.time_limit=40", "--set", "prior.obstacles=none"],
                                 tmp, "ros2late")
    sa = sb = None
    late: dict[str, list[tuple[int, bytes]]] = collections.defaultdict(list)
    lock = threading.Lock()
    ents: list[Any] = []
    try:
        sa = _session(ep)
        a = Follower(sa, run_id)
        deadline = time.monotonic() + 60
        while not any(t == cv.MAP for t, _, _ in a.samples):  # the run is under way
            assert time.monotonic() < deadline and proc.poll() is None, "no /map from the bridge"
            time.sleep(0.2)
        time.sleep(5.0)
        sb = _session(ep)
        seen_before = a.newest_seq()

        def on_late(s: Any) -> None:
            seq, _ts, _gid = wire.parse_attachment(s.attachment.to_bytes())
            with lock:
                late[_topic(str(s.key_expr))[0]].append((seq, s.payload.to_bytes()))

        for topic in LATE:
            key = wire.data_key(0, topic, cv.TOPICS[topic])
            depth = 1000 if topic == cv.ROSOUT else 1
            ents.append(zenoh.ext.declare_advanced_subscriber(
                sb, key, on_late, history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=depth),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True))
        r = lk.finish(proc, out, run_id, timeout=300)
    finally:
        for e in ents:
            e.undeclare()
        for s in (sb, sa):
            if s is not None:
                s.close()
        if proc.poll() is None:
            lk.kill_tree(proc, run_id)
    lk.assert_no_orphans(r)
    return {"run": r, "a": a, "late": dict(late), "before": seen_before}


def test_a_late_subscriber_gets_the_map_markers_and_past_log_from_the_cache(late_run: dict[str, Any]) -> None:
    late, before = late_run["late"], late_run["before"]
    for topic in LATE:
        assert late.get(topic), f"the late subscriber got nothing on {topic}"
    # /rosout keeps 1000: the late subscriber got the whole log, from its first record, long published.
    # (The others keep 1, and /map, the markers change during the run: the one cached when the history
    # query came may be newer than the newest published before B joined; tests/test_bridge_publish.py
    # shows the cached sample delivered where nothing is published after the subscriber joins.)
    assert min(seq for seq, _ in late[cv.ROSOUT]) == 1 <= before[cv.ROSOUT]
    m = wire.from_cdr(min(late[cv.MAP])[1], cv.TOPICS[cv.MAP])
    assert m.header.frame_id == "world" and m.info.width * m.info.height == len(m.data)
    texts = [wire.from_cdr(p, cv.TOPICS[cv.ROSOUT]).msg for _, p in late[cv.ROSOUT]]
    assert any("is live" in t for t in texts), texts[:5]  # the start of the run, long before it joined


def test_map_covers_the_known_obstacles_and_none_of_the_start_poses(late_run: dict[str, Any]) -> None:
    r, a = late_run["run"], late_run["a"]
    scen = json.loads((Path(r.out) / "scenario.json").read_text())
    maps = [wire.from_cdr(p, cv.TOPICS[cv.MAP]) for t, _, p in a.samples if t == cv.MAP]
    assert len(maps) >= 2, "the map is published as it grows"
    known = max(a.maps, key=lambda m: m.version)
    assert known.obstacles, "the robots found obstacles"
    final = maps[-1]
    res, w, h = final.info.resolution, final.info.width, final.info.height
    assert (w, h) == (round(scen["world"]["size"][0] / res), round(scen["world"]["size"][1] / res))
    data = np.asarray(final.data, dtype=np.int8).reshape(h, w)
    assert set(np.unique(data)) <= {-1, 0, 100} and (data == -1).any() and (data == 0).any()
    rng = np.random.default_rng(0)
    from hysense.runtime import geometry as geo

    for ob in known.obstacles:  # every point of every known obstacle is in an occupied cell
        poly = np.asarray(ob.polygon, dtype=float)
        pts = rng.uniform(poly.min(axis=0), poly.max(axis=0), (500, 2))
        pts = pts[[geo.point_in_convex(geo.as_poly(poly), q) for q in pts]]
        pts = pts[(pts >= 0).all(axis=1) & (pts[:, 0] < w * res) & (pts[:, 1] < h * res)]
        assert len(pts) and (data[(pts[:, 1] // res).astype(int), (pts[:, 0] // res).astype(int)] == 100).all(), ob.id
    for x, y, _th in scen["robots"]["starts"]:
        assert data[int(y // res), int(x // res)] != 100, (x, y)
    sizes = [int((np.asarray(m.data) == 100).sum()) for m in maps]
    assert sizes == sorted(sizes) and sizes[-1] > sizes[0]  # it grew, and never shrank
    cov = [wire.from_cdr(p, cv.TOPICS[cv.COVERAGE]) for t, _, p in a.samples if t == cv.COVERAGE]
    assert cov and set(np.unique(np.asarray(cov[-1].data))) <= {-1, 0}


def test_each_event_once_and_only_topics_with_data(late_run: dict[str, Any]) -> None:
    a = late_run["a"]
    logs = [wire.from_cdr(p, cv.TOPICS[cv.ROSOUT]) for t, _, p in a.samples if t == cv.ROSOUT]
    events = [wire.from_cdr(p, cv.TOPICS[cv.EVENTS]).data for t, _, p in a.samples if t == cv.EVENTS]
    assert [g.msg for g in logs] == events  # the same events, in the same order
    assert sum(e.startswith("done at tick") for e in events) == 1, events[-5:]
    assert len(events) == len(set(events)), collections.Counter(events).most_common(3)
    assert {g.level for g in logs} <= {cv.DEBUG, cv.INFO, cv.WARN, cv.ERROR, cv.FATAL}
    assert all(g.name.startswith("hysense.") for g in logs)
    published = {t for t, _, _ in a.samples}
    declared = {"/" + tok.split("/")[9].replace("%", "/").strip("/") for tok in a.tokens if "/MP/" in tok}
    assert declared and declared <= published | {cv.TARGETS}, declared - published

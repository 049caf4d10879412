"""End to end: ``hysense run`` of the paper scenario, with real world, agents and coordinator processes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest

from tests import launchkit as lk

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, lk.Run]:
    """Two lockstep runs with seed 1 and one with seed 2 (3 robots, paper scenario)."""
    tmp = tmp_path_factory.mktemp("lockstep")
    return {
        "a": lk.run([lk.PAPER, "--robots", "3", "--seed", "1"], tmp, "a"),
        "b": lk.run([lk.PAPER, "--robots", "3", "--seed", "1"], tmp, "b"),
        "c": lk.run([lk.PAPER, "--robots", "3", "--seed", "2"], tmp, "c"),
    }


def test_lockstep_run_completes_with_six_processes(lockstep_runs: dict[str, lk.Run]) -> None:
    r = lockstep_runs["a"]
    assert r.code == 0, r
    res = r.result
    assert res["completed"] is True and res["mode"] == "lockstep"
    assert res["classified"] >= res["goal"] == 6
    assert res["W1"] + res["wrong"] == res["classified"]
    assert res["distance"] > 0 and res["eta"] == pytest.approx((res["W1"] - res["W0"]) / res["distance"], rel=1e-3)
    assert res["collisions"] == 0, res["collisions_by_type"]
    assert res["lost_measurements"] == 0
    assert res["measurements"]["accurate"] > 0 and res["measurements"]["wide"] > 0
    pids = {p["pid"] for p in res["processes"]}
    roles = sorted(p["role"] for p in res["processes"])
    assert len(pids) >= 6, res["processes"]
    assert roles == ["agent", "agent", "agent", "coordinator", "router", "world"]
    assert all(p["exit_code"] == 0 for p in res["processes"]), res["processes"]
    assert sum(res["distance_per_robot"].values()) == pytest.approx(res["distance"], rel=1e-6)
    assert res["sim_time"] > 0 and res["ticks"] > 0
    assert "result:" in r.stdout and "recording:" in r.stdout


def test_same_seed_same_hash_other_seed_other_hash(lockstep_runs: dict[str, lk.Run]) -> None:
    a, b, c = (lockstep_runs[k].result for k in "abc")
    assert a["trajectory_hash"] and a["trajectory_hash"] == b["trajectory_hash"]
    for key in ("ticks", "classified", "W1", "wrong", "distance", "eta", "measurements", "beliefs"):
        assert a[key] == b[key], key
    assert c["trajectory_hash"] != a["trajectory_hash"]


def test_recording_verifies_and_holds_every_process(lockstep_runs: dict[str, lk.Run]) -> None:
    r = lockstep_runs["a"]
    rrd = Path(r.result["rrd"])
    assert rrd.exists()
    exe = Path(sys.executable).parent / "rerun"
    v = subprocess.run([str(exe) if exe.exists() else "rerun", "rrd", "verify", str(rrd)], capture_output=True,
                       text=True, timeout=120, env=dict(os.environ, CI="true"))
    assert v.returncode == 0, v.stderr[-2000:]
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    recordings = reader.recordings()
    assert len(recordings) == 1, recordings
    assert recordings[0].recording_id == r.run_id and recordings[0].application_id == "hysense"
    entities = {str(ch.entity_path) for ch in reader.stream(store=recordings[0]).to_chunks()}
    assert any(e.startswith("/world") for e in entities), sorted(entities)[:50]
    assert any(e.startswith("/coordinator") for e in entities), sorted(entities)[:50]
    for i in range(3):
        assert any(e.startswith(f"/robots/{i}/") for e in entities), (i, sorted(entities)[:80])
    for who in ("world/0", "coordinator/0", "agent/0", "agent/1", "agent/2"):
        assert any(e.startswith(f"/processes/{who}/") for e in entities), (who, sorted(entities)[:80])


def test_realtime_run_completes(tmp_path: Path) -> None:
    r = lk.run([lk.PAPER, "--robots", "3", "--seed", "3", "--realtime", "20"], tmp_path, "rt", timeout=400)
    assert r.code == 0, r
    assert r.result["mode"] == "realtime" and r.result["completed"]
    assert r.result["collisions"] == 0
    # paced at 20x: wall time is at least sim time / 20 (minus start-up it cannot be faster)
    assert r.result["wall_time"] >= r.result["sim_time"] / 20 * 0.9


def test_bare_zenoh_client_decodes_ticks_observations_and_plans(tmp_path: Path) -> None:
    """A client with only zenoh and msgpack, following docs/PROTOCOL.md, watches a live run."""
    import zenoh

    from hysense.launch.run import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc, out, run_id = lk.start([lk.PAPER, "--robots", "3", "--seed", "4", "--listen", ep,
                                  "--set", "world.time_limit=40"], tmp_path, "bare")
    seen: dict[str, list] = {"tick": [], "obs": [], "plan": []}
    lock = threading.Lock()
    session = None
    try:
        deadline = time.monotonic() + 30
        while session is None and time.monotonic() < deadline:
            try:
                cfg = zenoh.Config()
                cfg.insert_json5("mode", '"client"')
                cfg.insert_json5("connect/endpoints", f'["{ep}"]')
                cfg.insert_json5("scouting/multicast/enabled", "false")
                session = zenoh.open(cfg)
            except Exception:
                time.sleep(0.2)
        assert session is not None, "could not connect to the run's router"

        def cb(kind: str):
            def f(sample) -> None:
                d = msgpack.unpackb(sample.payload.to_bytes(), raw=False, strict_map_key=False)
                with lock:
                    seen[kind].append(d)
            return f

        subs = [session.declare_subscriber(f"hs/{run_id}/world/tick", cb("tick")),
                session.declare_subscriber(f"hs/{run_id}/robot/*/obs", cb("obs")),
                session.declare_subscriber(f"hs/{run_id}/coord/plan", cb("plan"))]
        end = time.monotonic() + 120
        while time.monotonic() < end:
            with lock:
                if all(len(v) >= 20 for v in seen.values()):
                    break
            time.sleep(0.1)
        for s in subs:
            s.undeclare()
    finally:
        if session is not None:
            session.close()
        r = lk.finish(proc, out, run_id, timeout=300)
        lk.assert_no_orphans(r)
    with lock:
        ticks, obs, plans = seen["tick"], seen["obs"], seen["plan"]
    assert len(ticks) >= 20 and len(obs) >= 20 and len(plans) >= 20, {k: len(v) for k, v in seen.items()}
    ks = [t["k"] for t in ticks]
    assert ks == sorted(ks) and all(t["_v"] == 1 for t in ticks)
    assert all(isinstance(t["t"], float) and isinstance(t["robots_live"], list) for t in ticks)
    o = obs[-1]
    assert len(o["pose"]) == 3 and isinstance(o["scan_ranges"], bytes)
    assert len(o["scan_ranges"]) == len(o["scan_angles"]) and len(o["scan_ranges"]) % 4 == 0
    import struct

    ranges = struct.unpack(f"<{len(o['scan_ranges']) // 4}f", o["scan_ranges"])
    assert all(0 <= x <= 10.0 + 1e-6 for x in ranges)
    p = plans[-1]
    assert isinstance(p["assignments"], dict) and isinstance(p["targets"], list)
    assert all(abs(sum(t["belief"]) - 1) < 1e-6 for t in p["targets"])


def test_bad_input_exits_2_and_starts_nothing(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(lk.REPO))
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nl0 = 'far'\n")
    cases = [
        ([str(tmp_path / "missing.toml")], "missing.toml"),
        ([str(bad)], "planner.l0"),
        ([lk.PAPER, "--policy", "psychic"], "--policy"),
        ([lk.PAPER, "--set", "planner.nope=1"], "planner.nope"),
        ([lk.PAPER, "--bogus"], "--bogus"),
        ([lk.PAPER, "--fault", "explode:world@3"], "explode"),
    ]
    for args, needle in cases:
        before = set(os.listdir(tmp_path))
        p = subprocess.run([sys.executable, "-m", "hysense.launch", "run", *args, "--out", str(tmp_path / "o")],
                           cwd=lk.REPO, env=env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (args, p.stderr)
        lines = [x for x in p.stderr.strip().splitlines() if x]
        assert len(lines) == 1 and needle in lines[0], (args, p.stderr)
        assert set(os.listdir(tmp_path)) == before, "a refused run must not create its run directory"

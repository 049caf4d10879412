"""The router and node processes: the router serves and stops cleanly; a node ends on Control(shutdown),
on SIGTERM and when the launcher's token vanishes, refuses a bad fault spec, and records what it
does (runtime/recording.py: capture file names, ids and timelines; a disabled recording is a no-op)."""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest

from hysense.runtime import keys
from hysense.runtime.bus import Peer
from hysense.runtime.messages import Control
from hysense.runtime.node import Node
from tests.buskit import delivers, open_bus
from tests.helpers import Children, free_endpoint, router, run_id, stop, wait_until


@pytest.fixture
def ep() -> Iterator[str]:
    with router() as endpoint:
        yield endpoint


def test_router_process_serves_and_stops_cleanly() -> None:
    endpoint = free_endpoint()
    run = run_id()
    with Children() as kids:
        rp = kids.spawn(["-m", "hysense.runtime.router", "--listen", endpoint])
        assert rp.stdout is not None
        line = rp.stdout.readline().decode()
        assert line.strip() == f"ready {endpoint}", kids.stderr(rp)
        a, b = open_bus(run, endpoint), open_bus(run, endpoint, "world")
        try:
            assert delivers(a, b, run)
        finally:
            a.close()
            b.close()
        assert stop(rp) == 0


def _node_cmd(run: str, ep: str, *extra: str) -> list[str]:
    return ["-c", "import sys; from hysense.runtime.node import Node; sys.exit(Node.main())",
            "--run", run, "--connect", ep, "--no-record", "--incarnation", "5", *extra]


def test_node_lifecycle_control_shutdown(ep: str) -> None:
    run = run_id()
    launcher = open_bus(run, ep, "launch", "0", 1)
    try:
        with Children() as kids:
            p = kids.spawn(_node_cmd(run, ep, "--id", "4"))
            assert launcher.wait_live(lambda ps: Peer("node", "4", 5) in ps, timeout=20.0), kids.stderr(p)
            launcher.put(keys.control(run), Control(cmd="shutdown", reason="test"))
            assert p.wait(10.0) == 0, kids.stderr(p)
            assert wait_until(lambda: launcher.live("node") == [], timeout=3.0)
            assert "shutdown requested: test" in kids.stderr(p)
    finally:
        launcher.close()


def test_node_exits_on_sigterm_and_when_launcher_vanishes(ep: str) -> None:
    run = run_id()
    launcher = open_bus(run, ep, "launch", "0", 1)
    watcher = open_bus(run, ep, "world", "0", 1)
    try:
        launcher.declare_alive()
        with Children() as kids:
            term = kids.spawn(_node_cmd(run, ep, "--id", "1"))
            orphan = kids.spawn(_node_cmd(run, ep, "--id", "2", "--launcher-token"))
            assert watcher.wait_live(lambda ps: {Peer("node", "1", 5), Peer("node", "2", 5)} <= set(ps),
                                     timeout=20.0), kids.stderr(term) + kids.stderr(orphan)
            assert stop(term, signal.SIGTERM) == 0, kids.stderr(term)
            launcher.close()  # the launcher dies: its token vanishes
            assert orphan.wait(Node.LAUNCHER_GRACE + 10.0) == 0, kids.stderr(orphan)
            assert "launcher token vanished" in kids.stderr(orphan)
    finally:
        launcher.close()
        watcher.close()


def test_node_refuses_a_bad_fault_spec() -> None:
    run = run_id()
    with Children() as kids:
        bad = kids.spawn(_node_cmd(run, free_endpoint(), "--fault", "drop:robot/*/cmd:2"))
        assert bad.wait(20.0) == 2, kids.stderr(bad)
        assert "probability '2' is out of range" in kids.stderr(bad)


# ---------------------------------------------------------------------------- recording


def _rrd_summary(path: object) -> tuple[list[tuple[str, str]], set[str], set[str]]:
    from rerun.chunk import RrdReader

    rd = RrdReader(str(path))
    stores = [(e.application_id, e.recording_id) for e in rd.recordings()]
    entities, columns = set(), set()
    for c in rd.store().stream().to_chunks():
        entities.add(str(c.entity_path))
        columns.update(c.to_record_batch().schema.names)
    return stores, entities, columns


def test_recording_file_ids_and_timelines(tmp_path: object) -> None:
    """A process records to DIR/rrd/{role}-{id}-{inc}.hsrec; rendered (here at close, as a node
    started by hand does) it is one recording with the run's ids, the timelines and the process."""
    from hysense.runtime.recording import capture_path, close_recording, open_recording, rrd_path
    from hysense.runtime.records import AgentPose

    rec = open_recording("run-7", "agent", "2", 11, tmp_path, render_at_close=True)
    assert rec and rec.path == capture_path(tmp_path, "agent", "2", 11)
    assert rec.path.name == "agent-2-11.hsrec" and rec.path.parent.name == "rrd"
    rec.write_all(AgentPose(k, 0.1 * k, 2, float(k), 0.0, "explore") for k in range(5))
    close_recording(rec)
    close_recording(rec)  # twice is harmless
    stores, entities, columns = _rrd_summary(rrd_path(tmp_path, "agent", "2", 11))
    assert stores == [("hysense", "run-7")]  # same app id and recording id in every process: one recording
    assert {"/robots/2/position", "/processes/agent/2/11"} <= entities
    assert {"tick", "sim_time", "Points2D:positions"} <= columns


def test_disabled_recording_is_a_falsy_noop(tmp_path: object) -> None:
    from hysense.runtime.recording import NullRecording, close_recording, open_recording

    for rec in (open_recording("r", "world", 0, 1, tmp_path, enabled=False),
                open_recording("r", "world", 0, 1, None)):
        assert isinstance(rec, NullRecording) and not rec and not rec.is_enabled()
        assert rec.write(object()) is None
        assert rec.write_all([object()]) is None
        close_recording(rec)
    from pathlib import Path

    assert not (Path(str(tmp_path)) / "rrd").exists()


def test_node_with_out_writes_a_complete_recording(ep: str, tmp_path: object) -> None:
    run = run_id()
    launcher = open_bus(run, ep, "launch", "0", 1)
    try:
        with Children() as kids:
            cmd = [a for a in _node_cmd(run, ep, "--id", "3") if a != "--no-record"]
            p = kids.spawn([*cmd, "--out", str(tmp_path)])
            assert launcher.wait_live(lambda ps: Peer("node", "3", 5) in ps, timeout=20.0), kids.stderr(p)
            assert stop(p, signal.SIGINT) == 0, kids.stderr(p)
        from pathlib import Path

        path = Path(str(tmp_path)) / "rrd" / "node-3-5.rrd"
        stores, _, _ = _rrd_summary(path)
        assert stores == [("hysense", run)]
    finally:
        launcher.close()

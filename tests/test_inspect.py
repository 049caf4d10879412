"""``hysense inspect``: a run's merged recording read back with rerun.chunk.RrdReader (issue 6).

The recordings here are made the way a run makes them: one ``runtime.recording.open_recording``
capture stream per process, each written to ``DIR/rrd/…``, rendered into one ``run.rrd`` by
``recorder.session.render`` with the blueprint of ``recorder.blueprint``. A process killed mid-run is
a subprocess writing its stream that gets SIGKILL. The end-to-end tests at the bottom
run the real system (``hysense run`` with a fault) once it is complete.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hysense.recorder.inspect import InspectError, format_report, inspect_rrd
from hysense.recorder.session import render
from hysense.runtime.messages import ObstacleInfo
from hysense.runtime.recording import close_recording, open_recording
from hysense.runtime.records import BeliefRow, Event, ModeChange, WorldFrame, WorldScene
from tests.helpers import REPO, Children, child_env, rerun_exe, run_id, serve_grpc, wait_until

PAPER = REPO / "scenarios" / "paper.toml"
DT = 0.1


def _world(out: Path, run: str, ticks: int) -> None:
    rec = open_recording(run, "world", "0", 11, out)
    rec.write(WorldScene(size=(10.0, 10.0), robots=1, robot_radius=0.3,
                         obstacles=[ObstacleInfo(0, [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)])], targets=[],
                         scan_angles=[0.0], fov_outlines=[], fov_every=10))
    rec.write_all(WorldFrame(k, k * DT, [(k * 0.1, 0.0, 0.0)], [], [], []) for k in range(ticks))
    rec.write(Event.of(5, 5 * DT, "[world] detection: target 3 by robot 0"))
    close_recording(rec)


def _coordinator(out: Path, run: str, ticks: int) -> None:
    rec = open_recording(run, "coordinator", "0", 22, out)
    rec.write_all(BeliefRow(k, k * DT, 3, [0.5, 0.25, 0.25], h, 0.5)
                  for k, h in enumerate(np.linspace(1.1, 0.2, ticks)))
    for k, text in ((9, "[coordinator] classified: target 3 as mine_a"),
                    (2, "[coordinator] assigned: robot 0 -> target 3")):  # written out of order
        rec.write(Event.of(k, k * DT, text))
    close_recording(rec)


def _agent(out: Path, run: str) -> None:
    rec = open_recording(run, "agent", "0", 33, out)
    rec.write_all(ModeChange(k, k * DT, 0, mode, []) for k, mode in
                  ((0, "EXPLORE"), (1, "EXPLORE"), (6, "EXPLOIT"), (8, "EXPLOIT")))
    close_recording(rec)


def _launcher(out: Path, run: str) -> None:
    rec = open_recording(run, "launch", "0", 1, out)
    rec.write(Event.of(7, 7 * DT, "[launch] fault injected: kill:agent:1@0.7 (SIGKILL to agent-1)", "WARN"))
    close_recording(rec)


def _merged(tmp: Path, run: str, ticks: int = 12) -> Path:
    _world(tmp, run, ticks)
    _coordinator(tmp, run, ticks)
    _agent(tmp, run)
    _launcher(tmp, run)
    summary = render(tmp, run, scenario=PAPER)
    assert summary["files"] == 4 and not summary["errors"] and not summary["refused"], summary
    return tmp / "run.rrd"


def test_merged_recording_lists_processes_entities_ticks_and_sorted_events(tmp_path: Path) -> None:
    run = run_id("insp")
    info = inspect_rrd(_merged(tmp_path, run, ticks=12))
    assert info["recording_id"] == run and info["application_id"] == "hysense"
    procs = {(p["role"], p["id"], p["incarnation"]) for p in info["processes"]}
    assert procs == {("launch", "0", 1), ("world", "0", 11), ("coordinator", "0", 22), ("agent", "0", 33)}
    assert all(p["pid"] == os.getpid() for p in info["processes"])
    ents = info["entities"]
    assert ents["/world/robots/0"] == 12 and ents["/coordinator/entropy/3"] == 12 + 1  # (+ its series name)
    assert ents["/world/obstacles"] == 1 and ents["/robots/0/mode"] == 4
    assert ents["/events"] == 4
    assert not any(e.startswith("/__") for e in ents)
    assert info["ticks"] == [0, 11]
    assert info["sim_time"] == pytest.approx([0.0, 1.1])
    got = [(e["tick"], e["text"]) for e in info["events"]]
    assert got == [
        (0, "r0 EXPLORE"),
        (2, "[coordinator] assigned: robot 0 -> target 3"),
        (5, "[world] detection: target 3 by robot 0"),
        (6, "r0 EXPLOIT"),  # the repeated EXPLORE at tick 1 and EXPLOIT at tick 8 are not changes
        (7, "[launch] fault injected: kill:agent:1@0.7 (SIGKILL to agent-1)"),
        (9, "[coordinator] classified: target 3 as mine_a"),
    ]
    by_tick = {e["tick"]: e for e in info["events"]}
    assert by_tick[7]["source"] == "launch" and by_tick[7]["level"] == "WARN"
    assert by_tick[6]["source"] == "agent/0" and by_tick[6]["entity"] == "/robots/0/mode"
    assert by_tick[5]["sim_time"] == pytest.approx(0.5)
    assert [e["kind"] for e in info["events"]] == ["mode", "assignment", "detection", "mode", "fault",
                                                   "classification"]
    assert info["blueprint"] is not None and info["blueprint"]["application_id"] == "hysense"
    assert info["blueprint"]["hidden"] == ["/truth"]


def test_cli_json_and_text(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hysense.recorder.inspect import main

    run = run_id("insp")
    rrd = _merged(tmp_path, run, ticks=5)
    assert main([str(rrd), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert {"recording_id", "processes", "entities", "ticks", "events"} <= set(obj)
    assert obj["recording_id"] == run and obj["ticks"] == [0, 9]  # events reach tick 9
    assert main([str(rrd)]) == 0
    text = capsys.readouterr().out
    assert run in text and "processes (4)" in text and "/coordinator/entropy/3" in text
    assert "fault injected: kill:agent:1" in text
    assert text.strip() == format_report(inspect_rrd(rrd)).strip()
    assert inspect_rrd(rrd.parent)["entities"] == obj["entities"]  # the run directory names its run.rrd


@pytest.mark.parametrize(("entity", "text", "kind"), [
    ("/robots/3/mode", "exploit: assigned [1]; explore -> exploit", "mode"),
    ("/events", "robot 1 lost; its targets [9, 6] are reassigned", "fault"),
    ("/events", "[launch] agent-1 (pid 7, incarnation 1) exited with code -9", "fault"),
    ("/events", "[launch] SIGCONT agent 1", "fault"),
    ("/events", "target 0 classified as clutter (p = 0.988, robot 0)", "classification"),
    ("/events", "target 3 detected (robot 2)", "detection"),
    ("/events", "assignments: 0→[1, 0], 1→[8, 5]", "assignment"),
    ("/events", "done: goal at t = 18.4 s, 6/6 classified", "done"),
    ("/events", "robot 1 measured target 5: z = 0, λ = 1", "measurement"),
    ("/events", "robot 0 joined (incarnation 1)", "other"),
])
def test_event_kinds(entity: str, text: str, kind: str) -> None:
    from hysense.recorder.inspect import KINDS, event_kind

    assert event_kind(entity, text) == kind and kind in KINDS


def test_not_a_recording_is_refused_with_status_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hysense.recorder.inspect import main

    bad = tmp_path / "notes.rrd"
    bad.write_text("not a recording\n")
    with pytest.raises(InspectError):
        inspect_rrd(bad)
    assert main([str(bad)]) == 2
    assert main([str(tmp_path / "missing.rrd")]) == 2
    assert main([str(tmp_path)]) == 2  # a directory without run.rrd
    err = capsys.readouterr().err
    assert "not a readable Rerun file" in err and "no such file" in err
    assert main([str(tmp_path / "run.mcap")]) == 2  # an export: the launcher reads it (bridge/mcap_export.py)
    assert "an MCAP export, not a Rerun file" in capsys.readouterr().err


def test_hysense_inspect_runs_the_recorders_command(tmp_path: Path) -> None:
    """The launcher does not import the recorder: ``hysense inspect`` becomes ``python -m hysense.recorder.inspect``."""
    rrd = _merged(tmp_path, run_id("disp"), ticks=5)

    def hysense(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "hysense.launch", "inspect", *args], cwd=REPO, env=child_env(),
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)

    r = hysense(str(rrd), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["entities"] == inspect_rrd(rrd)["entities"]
    r = hysense(str(tmp_path / "missing.rrd"))
    assert r.returncode == 2 and r.stderr.strip() == f"hysense: inspect: {tmp_path / 'missing.rrd'}: no such file"
    r = hysense("--help")
    assert r.returncode == 0 and r.stdout.startswith("usage: hysense inspect [-h] [--json] rrd")
    r = hysense(str(rrd), "--bogus")
    assert r.returncode == 2 and r.stderr.strip() == "hysense: unrecognized arguments: --bogus"


_WRITER = textwrap.dedent("""
    import sys, time
    from hysense.runtime.recording import open_recording
    from hysense.runtime.records import AgentPose
    out, run = sys.argv[1], sys.argv[2]
    rec = open_recording(run, "agent", "1", 44, out)
    k = 0
    while True:
        rec.write(AgentPose(k, k * 0.1, 1, k * 0.1, 1.0, "explore"))
        if k == 40:
            print("ready", flush=True)
        k += 1
        time.sleep(0.002)
""")


def _killed_writer(out: Path, run: str) -> None:
    """A process writing its recording, SIGKILLed mid-run (its file has no footer)."""
    with Children() as kids:
        p = kids.spawn(["-c", _WRITER, str(out), run], env=child_env())
        assert p.stdout is not None
        line = p.stdout.readline()
        assert line.strip() == b"ready", kids.stderr(p)
        p.send_signal(signal.SIGKILL)
        assert p.wait(10) == -signal.SIGKILL


def test_recording_with_a_killed_process_is_merged_and_inspectable(tmp_path: Path) -> None:
    run = run_id("insp")
    _killed_writer(tmp_path, run)
    part = tmp_path / "rrd" / "agent-1-44.hsrec"
    alone = inspect_rrd(part)  # the cut capture file itself can be read
    assert any("capture file" in n for n in alone["notes"]), alone["notes"]
    assert alone["entities"]["/robots/1/position"] >= 41
    assert [(p["role"], p["id"], p["incarnation"]) for p in alone["processes"]] == [("agent", "1", 44)]
    _world(tmp_path, run, 30)
    summary = render(tmp_path, run, scenario=PAPER)
    assert summary["files"] == 2 and not summary["errors"], summary
    rrd = tmp_path / "run.rrd"
    v = subprocess.run([rerun_exe(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, CI="true"))
    assert v.returncode == 0, v.stderr[-2000:]
    info = inspect_rrd(rrd)
    assert info["recording_id"] == run
    assert {(p["role"], p["id"]) for p in info["processes"]} == {("agent", "1"), ("world", "0")}
    assert info["entities"]["/robots/1/position"] >= 41  # what was flushed before the kill survives
    assert info["entities"]["/world/robots/0"] == 30
    assert info["ticks"][0] == 0 and info["ticks"][1] >= 40
    assert info["blueprint"] is not None


def test_connect_viewer_streams_to_a_grpc_server(tmp_path: Path) -> None:
    """``--connect-viewer URL``: a node's stream reaches a headless Rerun gRPC server on loopback
    (the server saves what it receives; the viewer itself cannot run here)."""
    from tests.helpers import free_port

    port = free_port()
    saved = tmp_path / "received.rrd"
    run = run_id("view")
    with Children() as kids:
        srv = serve_grpc(kids, port, saved)
        code = textwrap.dedent(f"""
            from hysense.runtime.recording import open_recording, close_recording
            from hysense.runtime.records import AgentPose
            rec = open_recording({run!r}, "world", "0", 5, None,
                                 connect_viewer="rerun+http://127.0.0.1:{port}/proxy")
            for k in range(25):
                rec.write(AgentPose(k, k * 0.1, 0, float(k), 0.0, "explore"))
            close_recording(rec)
        """)
        w = kids.spawn(["-c", code])
        assert w.wait(60) == 0, kids.stderr(w)

        def arrived() -> dict[str, Any] | None:
            try:
                info = inspect_rrd(saved)
            except InspectError:
                return None
            return info if info["entities"].get("/robots/0/position") == 25 else None

        assert wait_until(arrived, timeout=20, interval=0.1), kids.stderr(srv)
        info = inspect_rrd(saved)
        assert info["recording_id"] == run and info["ticks"] == [0, 24]
        assert [(p["role"], p["id"], p["incarnation"]) for p in info["processes"]] == [("world", "0", 5)]


# ---------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def faulted_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A real lockstep run of the paper scenario (at most 15 s of sim time) in which agent 1 is
    SIGKILLed at sim time 3 s, streamed live with ``--connect-viewer`` to a gRPC server as well;
    the run carries the server's saved stream as ``r.live``."""
    from tests import launchkit as lk
    from tests.helpers import free_port

    tmp = tmp_path_factory.mktemp("insp-e2e")
    port = free_port()
    saved = tmp / "live.rrd"
    with Children() as kids:
        serve_grpc(kids, port, saved)
        r = lk.run([lk.PAPER, "--robots", "3", "--seed", "3", "--set", "world.time_limit=15",
                    "--fault", "kill:agent:1@3", "--connect-viewer", f"rerun+http://127.0.0.1:{port}/proxy"],
                   tmp, "insp", timeout=400)

        def arrived() -> bool:
            try:
                info = inspect_rrd(saved)
            except InspectError:
                return False
            return len(info["processes"]) >= 6 and info["ticks"] is not None and r.result.get("ticks") is not None \
                and info["ticks"][1] >= r.result["ticks"] - 1

        wait_until(arrived, timeout=30, interval=0.2)  # asserted in the test, with what did arrive
    r.live = saved
    return r


@pytest.mark.e2e
def test_fresh_run_lists_entities_of_every_process_and_the_fault(faulted_run: Any) -> None:
    r = faulted_run
    assert r.result.get("rrd"), r
    info = inspect_rrd(r.result["rrd"])
    assert info["recording_id"] == r.run_id
    roles = sorted((p["role"], p["id"]) for p in info["processes"])
    assert roles == [("agent", "0"), ("agent", "1"), ("agent", "2"), ("coordinator", "0"), ("launch", "0"),
                     ("world", "0")], info["processes"]
    pids = {(p["role"], p["id"]): p["pid"] for p in info["processes"]}
    started = {(p["role"], p["id"]): p["pids"] for p in r.result["processes"]}
    for key, pid in pids.items():
        if key[0] != "launch":
            assert pid in started[key], (key, pid, started)
    ents = info["entities"]
    for prefix in ("/world/", "/coordinator/", "/robots/0/", "/robots/1/", "/robots/2/", "/events"):
        assert any(e.startswith(prefix) and n > 0 for e, n in ents.items()), (prefix, sorted(ents))
    first, last = info["ticks"]
    assert first == 0 and last >= 100  # well past the fault at 3 s (dt 0.1)
    texts = [e["text"] for e in info["events"]]
    injected = [e for e in info["events"] if "fault injected: kill:agent:1@3" in e["text"]]
    assert len(injected) == 1, texts[-40:]
    assert injected[0]["source"] == "launch" and injected[0]["sim_time"] >= 3.0
    assert injected[0]["kind"] == "fault"
    detected = [e for e in info["events"] if "fault detected: kill:agent:1@3" in e["text"]]
    assert detected and detected[0]["tick"] >= injected[0]["tick"], texts[-40:]
    keys = [(-1 if e["tick"] is None else e["tick"], -1.0 if e["sim_time"] is None else e["sim_time"])
            for e in info["events"]]
    assert keys == sorted(keys)
    modes = [e for e in info["events"] if e["entity"].endswith("/mode")]
    assert {e["entity"] for e in modes} >= {"/robots/0/mode", "/robots/1/mode", "/robots/2/mode"}


@pytest.mark.e2e
def test_run_with_a_killed_agent_is_merged_and_inspectable(faulted_run: Any) -> None:
    r = faulted_run
    parts = sorted((r.out / "rrd").glob("agent-1-*.hsrec"))
    assert len(parts) == 1
    cut = inspect_rrd(parts[0])  # the killed agent's own capture file: cut short, still readable
    assert any("capture file" in n for n in cut["notes"]), cut["notes"]
    v = subprocess.run([rerun_exe(), "rrd", "verify", r.result["rrd"]], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, CI="true"))
    assert v.returncode == 0, v.stderr[-2000:]
    info = inspect_rrd(r.result["rrd"])
    assert info["blueprint"] is not None and info["blueprint"]["hidden"] == ["/truth"]
    mine = {e: n for e, n in cut["entities"].items() if e.startswith("/robots/1/")}
    assert mine
    for e, n in mine.items():  # what the killed agent wrote before the kill is in the merged file
        assert info["entities"].get(e, 0) >= n, (e, n, info["entities"].get(e))
    assert cut["ticks"][1] < info["ticks"][1]  # and the others went on after it


@pytest.mark.e2e
def test_hysense_run_connect_viewer_streams_every_process(faulted_run: Any) -> None:
    """``hysense run --connect-viewer URL``: every process of the run streamed live to a Rerun gRPC
    server on loopback, besides writing its own file; the killed agent up to its kill."""
    r = faulted_run
    live = inspect_rrd(r.live)
    assert live["recording_id"] == r.run_id
    assert sorted((p["role"], p["id"]) for p in live["processes"]) == [
        ("agent", "0"), ("agent", "1"), ("agent", "2"), ("coordinator", "0"), ("launch", "0"), ("world", "0")]
    filed = inspect_rrd(r.result["rrd"])
    for prefix in ("/world/", "/coordinator/", "/robots/0/", "/robots/1/", "/robots/2/"):
        assert any(e.startswith(prefix) for e in live["entities"]), (prefix, sorted(live["entities"]))
    assert live["ticks"] == filed["ticks"]  # the live stream got as far as the files
    assert any("fault injected: kill:agent:1@3" in e["text"] for e in live["events"])

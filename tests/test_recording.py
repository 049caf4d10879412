"""Records (runtime/records.py), capture files (runtime/recording.py) and the recorder (recorder/).

A record written by a node comes back equal from its capture file; every record type is drawn as
the entities of recorder/render.py; a capture file survives a kill; a bad record is refused,
counted and named, and changes nothing but itself; only recorder/ imports rerun.
"""

from __future__ import annotations

import json
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hysense.runtime.messages import Coverage, ObstacleInfo, RobotTruth, Truth
from hysense.runtime.recording import MAGIC, MAX_RECORD, RecordReader, RecordStream, frame, iter_records
from hysense.runtime.records import (
    RECORD_TYPES,
    AgentPose,
    AssignLine,
    Assignments,
    BeliefRow,
    Event,
    Header,
    ModeChange,
    Progress,
    SceneTarget,
    ScoreCurve,
    ScorePoint,
    Trajectory,
    TreeUpdate,
    TruthScene,
    TruthTarget,
    WorldFrame,
    WorldScene,
)
from tests.helpers import REPO, Children, child_env, run_id

pytest.importorskip("rerun")

SQUARE = [(1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)]


def samples() -> list:
    """One record of every type but Header, in the order a run writes them."""
    scene = WorldScene(size=(10.0, 8.0), robots=2, robot_radius=0.3, obstacles=[ObstacleInfo(0, SQUARE)],
                       targets=[SceneTarget(1, SQUARE, (0.0, 1.0), True)], scan_angles=[-0.5, 0.0, 0.5],
                       fov_outlines=[[(0.0, 0.0), (1.0, 1.0), (1.0, -1.0)]], fov_every=2)
    return [
        scene,
        TruthScene([TruthTarget(1, SQUARE, 2, "mine_b", "good")]),
        *[WorldFrame(k, 0.1 * k, [(1.0 + k, 2.0, 0.1), (3.0, 4.0, -0.2)], [0], [1.0, 2.0, 3.0],
                     [(1.0 + k, 2.0)] if k == 2 else []) for k in range(4)],
        Event.of(2, 0.2, "target 1 detected (robot 0)"),
        Event.of(3, 0.3, "x" * 600, "WARN"),  # longer than the codec's longest string: cut in pieces
        ModeChange(0, 0.0, 1, "explore", []),
        ModeChange(3, 0.3, 1, "exploit", ["assigned [1]"]),
        TreeUpdate(1, 0.1, 1, "explore", milestones=[(1.0, 1.0), (2.0, 2.0)], values=[0.5, None],
                   feasible=[True, False], branches=[[(0.0, 0.0), (1.0, 1.0)]], path=[(0.0, 0.0), (1.0, 1.0)]),
        TreeUpdate(2, 0.2, 1, "explore", milestones=[], values=[], feasible=[], branches=[], path=[]),
        AgentPose(0, 0.0, 1, 3.0, 4.0, "explore"),
        AgentPose(1, 0.1, 1, 3.1, 4.0, "avoid"),
        Trajectory(1, 0.1, 1, [(3.0, 4.0), (3.1, 4.0)]),
        BeliefRow(0, 0.0, 1, [1 / 3, 1 / 3, 1 / 3], 1.58, 0.9),
        BeliefRow(2, 0.2, 1, [0.8, 0.1, 0.1], 0.92, 0.5),
        Assignments(0, 0.0, [AssignLine(0, 1, (1.0, 2.0), (1.5, 1.5))]),
        Assignments(3, 0.3, []),
        *[Progress(k, 0.1 * k, k // 2, 0.5 * k) for k in range(4)],
        Coverage(version=1, k=1, cell=5.0, nx=2, ny=2, rows=[[0, 2], [1, 1]], goals={0: (2.0, 3.0)}),
        Coverage(version=2, k=3, cell=5.0, nx=2, ny=2, rows=[[0, 2], [0, 2]], goals={}),
        Truth(k=3, t=0.3, classes={1: 2}, conditions={1: 0}, robots=[RobotTruth(0, 1.5, {})], collisions={},
              trajectory_hash="h", measurements_wide=1, measurements_accurate=1, ignored_commands=0,
              watchdog_stops=0),
        ScoreCurve([ScorePoint(0, 0.0, 0.0, 0, 0, 0.0, 1.58), ScorePoint(2, 0.2, 1.0, 1, 1, 0.0, 0.92),
                    ScorePoint(3, 0.3, 1.5, 2, 1, 1.0, 0.5)]),
    ]


def write_run(folder: Path, run: str, recs: list, role: str = "world") -> RecordStream:
    s = RecordStream(folder / "rrd" / f"{role}-0-1.hsrec", run, role, "0", 1)
    s.write_all(recs)
    s.disconnect()
    return s


def test_every_record_comes_back_equal(tmp_path: Path) -> None:
    recs = samples()
    assert {type(r) for r in recs} | {Header} == set(RECORD_TYPES)
    s = write_run(tmp_path, "r1", recs)
    r = RecordReader(s.path)
    back = r.read(final=True)
    assert r.header == s.header and r.header.incarnation == 1 and not r.bad and r.error is None
    assert [type(b) for b in back] == [type(x) for x in recs]
    for a, b in zip(recs, back, strict=True):  # (lists come back as tuples: compare the encodings)
        assert a.encode() == b.encode()
    ev = [b for b in back if isinstance(b, Event)]
    assert ev[1].line == "x" * 600 and all(len(p) <= 256 for p in ev[1].text)


def test_each_record_type_is_drawn_as_its_entities(tmp_path: Path) -> None:
    from hysense.recorder.inspect import inspect_rrd
    from hysense.recorder.session import render

    run = run_id("types")
    write_run(tmp_path, run, samples())
    summary = render(tmp_path, run)
    assert summary["records"] == len(samples()) and not summary["refused"] and not summary["errors"], summary
    info = inspect_rrd(tmp_path / "run.rrd")
    e = info["entities"]
    want = {
        "/processes/world/0/1": 1, "/world/map": 1, "/world/obstacles": 1, "/world/targets": 1, "/legend": 1,
        "/truth/targets": 1, "/world/robots/0": 4, "/world/robots/1": 4, "/world/scan/0": 4, "/world/scan/1": 4,
        "/world/fov/0": 2, "/world/fov/1": 2, "/world/measurements": 1, "/events": 2, "/robots/1/mode": 2,
        "/robots/1/milestones": 2, "/robots/1/tree": 2, "/robots/1/path": 2, "/robots/1/position": 2,
        "/robots/1/trajectory": 1, "/coordinator/beliefs/1": 2, "/coordinator/belief_bars/1": 2,
        "/coordinator/belief_bars/1/axes": 1, "/coordinator/entropy/1": 3, "/coordinator/value/1": 3,
        "/coordinator/assignments": 3, "/metrics/classified": 5, "/metrics/classified_per_metre": 5,
        "/truth/summary": 1, "/world/coverage/grid": 2, "/world/coverage/goals": 2,
        "/world": 1, "/robots": 1, "/truth": 1,  # (the map's y-up transform, recorder/render.py orient)
        # the score curve: a static SeriesLines and one row per point
        "/metrics/score": 4, "/metrics/confirmed": 4, "/metrics/wrong": 4, "/metrics/team_distance": 4,
        "/metrics/entropy": 4,
    }
    assert e == want
    # the only transforms: the map's y-up mirror on its trees, and the coverage grid's cell scale, which
    # nothing else is under (the goals are drawn in map coordinates beside it)
    from hysense.recorder.rrd import open_rrd

    scaled = {str(ch.entity_path) for ch in open_rrd(tmp_path / "run.rrd").chunks()
              if ch.to_record_batch().schema.get_field_index("Transform3D:scale") >= 0}
    assert scaled == {"/world", "/robots", "/truth", "/coordinator/assignments", "/world/coverage/grid"}
    texts = [x["text"] for x in info["events"]]
    assert "target 1 detected (robot 0)" in texts and "x" * 600 in texts and "r1 exploit: assigned [1]" in texts


def test_reader_follows_a_growing_file_and_drops_a_cut_last_record(tmp_path: Path) -> None:
    path = tmp_path / "a.hsrec"
    s = RecordStream(path, "r", "agent", "1", 2)
    s.write(Event.of(0, 0.0, "one"))
    reader = RecordReader(path)
    assert [r.line for r in reader.read()] == ["one"] and reader.header and reader.header.incarnation == 2
    assert reader.read() == []
    data = frame(Event.of(1, 0.1, "two"))
    with open(path, "ab") as f:  # half a record: not yet
        f.write(data[:9])
        f.flush()
        assert reader.read() == []
        f.write(data[9:])
        f.flush()
    assert [r.line for r in reader.read()] == ["two"]
    cut = frame(Event.of(2, 0.2, "three"))[:-3]  # a write interrupted mid-record
    with open(path, "ab") as f:
        f.write(cut)
    assert reader.read(final=True) == [] and reader.truncated == 1 and reader.error is None
    assert reader.truncated_bytes == len(cut) and reader.corrupt == 0
    assert [r.line for r in iter_records(path)] == ["one", "two"]


def test_a_corrupt_length_is_not_taken_for_a_cut_tail(tmp_path: Path) -> None:
    """A length that cannot be right (0, too large, past the end with whole records after it, or
    before bytes no record starts with) is damage: the reader skips to the next whole frame and says
    how many bytes it skipped; the records after it are read."""
    frames = [frame(Event.of(i, 0.1 * i, f"e{i}")) for i in range(5)]

    def read(body: bytes) -> tuple[list[str], RecordReader]:
        path = tmp_path / "c.hsrec"
        path.write_bytes(b"")
        s = RecordStream(path, "r", "agent", "1", 2)
        s._write(body)
        r = RecordReader(path)
        return [x.line for x in r.read(final=True)], r

    lines, r = read(b"".join(frames))
    assert lines == [f"e{i}" for i in range(5)] and r.corrupt == 0 and r.truncated == 0
    for bogus in (0, MAX_RECORD + 1, 10_000):  # zero, beyond any record, past the end of the file
        damaged = frames[2][:0] + struct.pack("<I", bogus) + frames[2][4:]
        lines, r = read(b"".join([*frames[:2], damaged, *frames[3:]]))
        assert lines == ["e0", "e1", "e3", "e4"], bogus
        assert (r.corrupt, r.corrupt_bytes, r.truncated) == (1, len(frames[2]), 0), bogus
    # the last frame's length past the end, before bytes no record starts with: corrupt, not cut
    lines, r = read(b"".join(frames[:4]) + struct.pack("<I", 500) + b"\xff\xfegarbage")
    assert lines == ["e0", "e1", "e2", "e3"] and r.truncated == 0 and r.corrupt_bytes == 4 + 9


def test_a_bad_record_is_refused_and_named_and_the_others_are_drawn(tmp_path: Path) -> None:
    from hysense.recorder.inspect import inspect_rrd
    from hysense.recorder.session import render

    run = run_id("bad")
    good = samples()
    scene = good[0]
    bad_frame = WorldFrame(5, 0.5, [(1.0, 1.0, 0.0)], [], [], [])  # one pose for two robots: not drawable
    s = RecordStream(tmp_path / "rrd" / "world-0-1.hsrec", run, "world", "0", 1)
    s.write(scene, *good[2:6])
    s.write(bad_frame)
    s._write(struct.pack("<I", 6) + b"\x04Nope" + b"\x80")  # a type nobody knows
    body = Event.of(6, 0.6, "fine").encode().replace(b"fine", b"\xff\xfe\xfd\xfc")  # not UTF-8
    s._write(struct.pack("<I", 1 + 5 + len(body)) + b"\x05Event" + body)
    s.write(Event.of(7, 0.7, "after"))
    s.disconnect()
    folder = tmp_path / "rrd"
    (folder / "junk-0-1.hsrec").write_bytes(b"not a capture file at all")
    (folder / "big-0-1.hsrec").write_bytes(MAGIC + struct.pack("<I", 1 << 30) + b"x")
    summary = render(tmp_path, run)
    assert set(summary["errors"]) == {"junk-0-1.hsrec", "big-0-1.hsrec"}, summary
    refused = summary["refused"]
    assert len(refused) == 3 and sum(refused.values()) == 3, refused
    assert any(k.startswith("world-0-1.hsrec: WorldFrame: RenderError: tick 5: 1 poses for 2 robots") for k in refused)
    assert any("Nope: unknown record type" in k for k in refused)
    assert any(re.match(r"world-0-1\.hsrec: Event: .*not UTF-8", k) for k in refused), refused
    info = inspect_rrd(tmp_path / "run.rrd")
    assert info["entities"]["/world/robots/0"] == 4  # the four good frames, drawn together
    assert [e["text"] for e in info["events"] if e["entity"] == "/events"] == ["after"]


def test_recorder_follows_a_run_and_finishes_when_stdin_closes(tmp_path: Path) -> None:
    """``python -m hysense.recorder DIR --follow``: renders while the files grow (a file that appears later
    too), and on stdin's end reads the rest, writes run.rrd and prints its summary."""
    run = run_id("follow")
    a = RecordStream(tmp_path / "rrd" / "agent-0-1.hsrec", run, "agent", "0", 1)
    with Children() as kids:
        p = kids.spawn(["-m", "hysense.recorder", str(tmp_path), "--run-id", run, "--follow", "--interval", "0.05"],
                       env=child_env(), stdin=subprocess.PIPE)
        for k in range(30):
            a.write(ModeChange(k, 0.1 * k, 0, f"m{k}", []))
        b = RecordStream(tmp_path / "rrd" / "agent-1-1.hsrec", run, "agent", "1", 1)
        b.write(ModeChange(2, 0.2, 1, "late", []))
        a.disconnect()
        b.disconnect()
        out, _ = p.communicate(timeout=120)
        assert p.returncode == 0, kids.stderr(p)
    summary = json.loads(out.decode().strip().splitlines()[-1])
    assert summary["files"] == 2 and summary["records"] == 31 and summary["rrd"] == str(tmp_path / "run.rrd")
    from hysense.recorder.inspect import inspect_rrd

    info = inspect_rrd(tmp_path / "run.rrd")
    assert info["recording_id"] == run and info["entities"]["/robots/0/mode"] == 30
    assert {(p["role"], p["id"]) for p in info["processes"]} == {("agent", "0"), ("agent", "1")}


def test_recorder_finishes_its_file_on_sigterm(tmp_path: Path) -> None:
    run = run_id("term")
    write_run(tmp_path, run, [Event.of(k, 0.1 * k, f"e{k}") for k in range(5)])
    with Children() as kids:
        p = kids.spawn(["-m", "hysense.recorder", str(tmp_path), "--run-id", run, "--follow"], env=child_env(),
                       stdin=subprocess.PIPE)
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        assert p.wait(120) == 0, kids.stderr(p)
    from hysense.recorder.inspect import inspect_rrd

    assert inspect_rrd(tmp_path / "run.rrd")["entities"]["/events"] == 5


def test_only_the_recorder_imports_rerun() -> None:
    """No node, no launcher module imports rerun when it runs; in the source, ``import rerun`` appears
    only under recorder/ (and tests), runtime/ imports nothing of launch/ or recorder/, launch/
    nothing of recorder/."""
    code = ("import sys, world.node, agents.node, coordinator.node, launch.run, launch.mission, launch.cli, "
            "runtime.recording; "
            "print(any(m == 'rerun' or m.startswith('rerun.') for m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                       env=child_env())
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    bad = []
    for f in sorted(REPO.glob("*/*.py")):
        pkg = f.relative_to(REPO).parts[0]
        if pkg in ("tests", "recorder", ".venv"):
            continue
        text = f.read_text()
        if re.search(r"^\s*import rerun", text, re.M):
            bad.append(f"{f}: import rerun")
        if pkg == "runtime" and re.search(r"^\s*(from|import) (launch|recorder)\b", text, re.M):
            bad.append(f"{f}: runtime imports launch/recorder")
        if pkg == "launch" and re.search(r"^\s*(from|import) recorder\b", text, re.M):
            bad.append(f"{f}: launch imports recorder")
    assert bad == []


def test_hysense_render_runs_the_recorder(tmp_path: Path) -> None:
    """``hysense render DIR`` becomes ``python -m hysense.recorder DIR`` (launch/ does not import recorder/)."""
    run = run_id("render")
    write_run(tmp_path, run, [Event.of(k, 0.1 * k, f"e{k}") for k in range(3)])
    r = subprocess.run([sys.executable, "-m", "hysense.launch", "render", str(tmp_path), "-o", str(tmp_path / "x.rrd")],
                       cwd=REPO, capture_output=True, text=True, timeout=120, env=child_env())
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["records"] == 3 and summary["rrd"] == str(tmp_path / "x.rrd") and not summary["refused"]

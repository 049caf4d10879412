"""Recording by capture (runtime/capture.py) and its recorder (launch/recorder.py).

A node's calls, captured and rendered by the recorder, must give the recording the same calls
made on a real ``rr.RecordingStream`` give; a capture file must survive a kill and a bad one must
change nothing but itself.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from launch.recorder import Renderer, render, render_files
from runtime.capture import (
    MAGIC,
    RR,
    CaptureError,
    CaptureReader,
    CaptureStream,
    Expr,
    evaluate,
    iter_records,
    pack,
    unpack,
)
from runtime.recording import set_time
from tests.helpers import REPO, Children, child_env, run_id

rerun = pytest.importorskip("rerun")


def _script(rr: Any, rec: Any) -> None:
    """The same logging, whatever ``rr`` (rerun or the capture stand-in) and ``rec`` are."""
    rec.log("world/map", rr.LineStrips2D([[[0, 0], [4, 0], [4, 3]]], colors=[(0, 0, 0)], radii=[0.08]), static=True)
    for k in range(6):
        set_time(rec, k, 0.1 * k)
        rec.log("robots/0/mode", rr.TextLog(f"mode {k // 3}", level="INFO"))
        if k == 4:
            rec.log("robots/0/tree", rr.Clear(recursive=False))
    ks = np.arange(10, dtype=np.int64)
    idx = [rr.TimeColumn("tick", sequence=ks), rr.TimeColumn("sim_time", duration=ks * 0.1)]
    xy = np.stack([ks * 0.5, ks * 0.25], axis=1).astype(np.float32)
    rec.send_columns("robots/0/position", indexes=idx,
                     columns=rr.Points2D.columns(positions=xy, colors=np.full((10, 3), 7, dtype=np.uint8),
                                                 radii=np.full(10, 0.35, dtype=np.float32)))
    seg = np.arange(10 * 2 * 2 * 2, dtype=np.float32).reshape(20, 2, 2)
    rec.send_columns("world/scan/0", indexes=idx,
                     columns=rr.LineStrips2D.columns(strips=seg).partition(np.full(10, 2)))
    rec.send_columns("coordinator/assignments", indexes=idx,  # a list of column lists (captured) is flattened
                     columns=[rr.LineStrips2D.columns(strips=[s for s in seg[:10]],
                                                      labels=[f"r→{i}" for i in range(10)]).partition([1] * 10),
                              rr.LineStrips2D.columns(radii=np.full(10, 0.08, dtype=np.float32))]
                     if rr is RR else
                     [*rr.LineStrips2D.columns(strips=[s for s in seg[:10]],
                                               labels=[f"r→{i}" for i in range(10)]).partition([1] * 10),
                      *rr.LineStrips2D.columns(radii=np.full(10, 0.08, dtype=np.float32))])
    rec.send_columns("coordinator/entropy/3", indexes=idx, columns=rr.Scalars.columns(scalars=np.linspace(1, 0, 10)))
    rec.log("processes/x", rr.AnyValues(role="world", pid=7), static=True)


def _batches(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Entity → its rows (column name → value), rerun's own entities and row ids left out."""
    from rerun.chunk import RrdReader

    rd = RrdReader(str(path))
    out: dict[str, list[dict[str, Any]]] = {}
    for ch in rd.stream(store=rd.recordings()[0]).to_chunks():
        ent = str(ch.entity_path)
        if ent.startswith("/__"):
            continue
        rb = ch.to_record_batch()
        names = [n for n in rb.schema.names if not n.startswith("rerun.") and n not in ("log_time", "log_tick")
                 and not n.endswith("RowId")]
        for row in rb.select(names).to_pylist():
            out.setdefault(ent, []).append(row)
    return {e: sorted(rows, key=repr) for e, rows in out.items()}


def test_captured_and_rendered_equals_logged_directly(tmp_path: Path) -> None:
    run = run_id("cap")
    direct = rerun.RecordingStream("hysense", recording_id=run)
    direct.set_sinks(rerun.FileSink(str(tmp_path / "direct.rrd")))
    _script(rerun, direct)
    direct.flush()
    direct.disconnect()
    cap = CaptureStream(tmp_path / "rrd" / "world-0-1.hsrec", run, "world", "0", 1)
    _script(cap.rr, cap)
    cap.disconnect()
    summary = render_files([cap.path], tmp_path / "captured.rrd", run)
    assert summary["records"] == cap.records - 1 and not summary["skipped"] and not summary["errors"], summary
    want, got = _batches(tmp_path / "direct.rrd"), _batches(tmp_path / "captured.rrd")
    assert set(want) <= set(got) and set(got) - set(want) == {"/processes/world/0/1"}
    for ent, rows in want.items():
        assert got[ent] == rows, ent


def test_numpy_arrays_and_expressions_round_trip() -> None:
    arrs = [np.arange(6, dtype=np.float32).reshape(2, 3), np.array([1, 2], dtype=np.uint8),
            np.array([True, False]), np.zeros((0, 2), dtype=np.int64)]
    e = RR.Points2D.columns(positions=arrs[0], radii=[0.1]).partition(arrs[1])
    back = unpack(pack(["x", arrs, e, (1, 2), np.float64(2.5)]))
    assert back[0] == "x" and back[3] == [1, 2] and back[4] == 2.5
    for a, b in zip(arrs, back[1], strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    assert isinstance(back[2], Expr) and repr(back[2]).startswith("rr.Points2D.columns")
    assert unpack(pack(np.array(["a", "b"]))) == ["a", "b"]  # strings go as lists


@pytest.mark.parametrize("expr", [
    RR.save("/tmp/x.rrd"),  # a method of the module that is not an archetype
    RR.spawn(),
    RR.Points2D.to_arrow_table(),  # an attribute not allowed
    Expr(("g", "hs:os.system")),
    Expr(("g", 3)),
    Expr(("c", Expr(("g", "TextLog")), "notalist", {})),
])
def test_evaluation_refuses_anything_but_rerun_archetypes(expr: Expr) -> None:
    import rerun as rr

    with pytest.raises(CaptureError):
        evaluate(unpack(pack(expr)), rr)


def test_reader_follows_a_growing_file_and_drops_a_cut_last_record(tmp_path: Path) -> None:
    path = tmp_path / "a.hsrec"
    cap = CaptureStream(path, "r", "agent", "1", 2)
    cap.log("a", RR.TextLog("one"))
    reader = CaptureReader(path)
    assert [r[1] for r in reader.read()] == ["a"] and reader.header and reader.header["incarnation"] == 2
    assert reader.read() == []
    data = pack(["log", "b", [], RR.TextLog("two"), False])
    with open(path, "ab") as f:  # half a record: not yet
        f.write(struct.pack("<I", len(data)) + data[:5])
        f.flush()
        assert reader.read() == []
        f.write(data[5:])
        f.flush()
    assert [r[1] for r in reader.read()] == ["b"]
    with open(path, "ab") as f:
        f.write(struct.pack("<I", 100) + b"cut")
    assert reader.read(final=True) == [] and reader.truncated == 1 and reader.error is None
    assert [r[1] for r in iter_records(path)] == ["a", "b"]


def test_bad_files_and_records_change_nothing_else(tmp_path: Path) -> None:
    run = run_id("bad")
    folder = tmp_path / "rrd"
    good = CaptureStream(folder / "world-0-1.hsrec", run, "world", "0", 1)
    set_time(good, 3, 0.3)
    good.log("events", RR.TextLog("fine"))
    evil = tmp_path / "evil.rrd"
    good.log("events", RR.save(str(evil)))  # refused on rendering
    good.log("events", RR.TextLog(text=RR.spawn()))  # refused inside an argument too
    good._record(["nope", 1])  # an unknown record
    good.disconnect()
    (folder / "junk-0-1.hsrec").write_bytes(b"not a capture file at all")
    (folder / "big-0-1.hsrec").write_bytes(MAGIC + struct.pack("<I", 1 << 30) + b"x")
    bad_ext = msgpack.packb(msgpack.ExtType(9, b"??"))
    (folder / "ext-0-1.hsrec").write_bytes(MAGIC + struct.pack("<I", len(bad_ext)) + bad_ext)
    summary = render(tmp_path, run)
    assert summary["files"] == 4 and summary["records"] == 4
    assert set(summary["errors"]) == {"junk-0-1.hsrec", "big-0-1.hsrec", "ext-0-1.hsrec"}, summary
    assert sum(summary["skipped"].values()) == 3, summary
    assert not evil.exists()
    from launch.inspect import inspect_rrd

    info = inspect_rrd(tmp_path / "run.rrd")
    assert info["entities"]["/events"] == 1 and [e["text"] for e in info["events"]] == ["fine"]


def test_recorder_follows_a_run_and_finishes_when_stdin_closes(tmp_path: Path) -> None:
    """``python -m launch.recorder DIR --follow``: renders while the files grow (a file that appears
    later too), and on stdin's end reads the rest, writes run.rrd and prints its summary."""
    run = run_id("follow")
    a = CaptureStream(tmp_path / "rrd" / "agent-0-1.hsrec", run, "agent", "0", 1)
    with Children() as kids:
        p = kids.spawn(["-m", "launch.recorder", str(tmp_path), "--run-id", run, "--follow", "--interval", "0.05"],
                       env=child_env(), stdin=subprocess.PIPE)
        for k in range(30):
            set_time(a, k, 0.1 * k)
            a.log("robots/0/mode", RR.TextLog(f"k{k}"))
        b = CaptureStream(tmp_path / "rrd" / "agent-1-1.hsrec", run, "agent", "1", 1)
        set_time(b, 2, 0.2)
        b.log("robots/1/mode", RR.TextLog("late"))
        a.disconnect()
        b.disconnect()
        out, _ = p.communicate(timeout=120)
        assert p.returncode == 0, kids.stderr(p)
    summary = json.loads(out.decode().strip().splitlines()[-1])
    assert summary["files"] == 2 and summary["records"] == 31 and summary["rrd"] == str(tmp_path / "run.rrd")
    from launch.inspect import inspect_rrd

    info = inspect_rrd(tmp_path / "run.rrd")
    assert info["recording_id"] == run and info["entities"]["/robots/0/mode"] == 30
    assert {(p["role"], p["id"]) for p in info["processes"]} == {("agent", "0"), ("agent", "1")}


def test_recorder_finishes_its_file_on_sigterm(tmp_path: Path) -> None:
    run = run_id("term")
    a = CaptureStream(tmp_path / "rrd" / "world-0-1.hsrec", run, "world", "0", 1)
    for k in range(5):
        set_time(a, k, 0.1 * k)
        a.log("events", RR.TextLog(f"e{k}"))
    with Children() as kids:
        p = kids.spawn(["-m", "launch.recorder", str(tmp_path), "--run-id", run, "--follow"], env=child_env(),
                       stdin=subprocess.PIPE)
        import time

        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        assert p.wait(120) == 0, kids.stderr(p)
    from launch.inspect import inspect_rrd

    assert inspect_rrd(tmp_path / "run.rrd")["entities"]["/events"] == 5


def test_renderer_is_imported_only_by_the_recorder() -> None:
    """No node imports rerun: that is the point of capturing."""
    code = ("import sys, world.node, agents.node, coordinator.node, launch.run, runtime.recording; "
            "print(any(m == 'rerun' or m.startswith('rerun.') for m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                       env=child_env())
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_renderer_counts_records_it_could_not_apply(tmp_path: Path) -> None:
    r = Renderer(run_id("x"), tmp_path / "x.rrd")
    r.apply(["log", "a", [["tick", "weird", 3]], RR.TextLog("t"), False], "f")
    r.apply("not a list", "f")
    r.apply(["log", "a", [], 5, False], "f")  # not an archetype: rerun refuses
    r.apply(["log", "a", [["tick", "sequence", 1]], RR.TextLog("ok"), False], "f")
    summary = r.close()
    assert sum(summary["skipped"].values()) == 3, summary

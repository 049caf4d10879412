"""The coordinator's records (coordinator/viz.py) as drawn by the recorder: the entities of DESIGN §9, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hysense.coordinator.core import Coordinator
from hysense.coordinator.viz import CoordViz
from hysense.runtime.messages import Measurement, Report
from hysense.runtime.recording import close_recording, open_recording
from hysense.runtime.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def read_entities(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out: dict[str, list] = {}
    for chunk in reader.store().stream().to_chunks():
        out.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    return out


def test_viz_logs_beliefs_series_assignments_metrics_and_events(tmp_path: Path) -> None:
    sc = load_scenario(PAPER, seed=0).public()
    core = Coordinator(sc, incarnation=1)
    rec = open_recording("viztest", "coordinator", "0", 1, tmp_path, render_at_close=True)
    viz = CoordViz(rec, core, flush_every=7)
    core.on_robot_joined(0, 1)
    for k in range(30):
        ms = [Measurement(id=(0, k), robot=0, target=2, sensor="accurate", z=1, condition=0, k=k, t=k * 0.1)] \
            if k % 10 == 0 else []
        core.on_report(Report(k=k, robot=0, incarnation=1, pose=(27.0, 2.0 + 0.1 * k, 0.0), vel=(1.0, 0.0),
                              mode="exploit", distance=0.1 * k, new_obstacles=[], new_targets=[],
                              measurements=ms))
        plan = core.make_plan(k)
        viz.log_tick(k, plan, core.drain_events())
    viz.flush()
    close_recording(rec)
    ents = read_entities(tmp_path / "rrd" / "coordinator-0-1.rrd")
    names = set(ents)
    for e in ("/coordinator/beliefs/2", "/coordinator/entropy/2", "/coordinator/value/2",
              "/coordinator/assignments", "/metrics/classified", "/metrics/classified_per_metre", "/events"):
        assert e in names, sorted(names)
    assert core.reg.classified() == [2]
    # the classified series ends at 1 and has one row per tick
    rows = [b for b in ents["/metrics/classified"] if any("Scalars:scalars" in c for c in b.schema.names)]
    vals = np.concatenate([np.concatenate(b.column("Scalars:scalars").to_pylist()) for b in rows])
    assert len(vals) == 30 and vals[0] == 0 and vals[-1] == 1
    # target 2's belief changed three times (k = 0, 10, 20): three entropy points, decreasing
    rows = [b for b in ents["/coordinator/entropy/2"] if any("Scalars:scalars" in c for c in b.schema.names)]
    h = np.concatenate([np.concatenate(b.column("Scalars:scalars").to_pylist()) for b in rows])
    assert len(h) == 3 and np.all(np.diff(h) < 0)


def test_beliefs_are_one_bar_chart_row_per_change(tmp_path: Path) -> None:
    sc = load_scenario(PAPER, seed=0).public()
    core = Coordinator(sc, incarnation=1)
    rec = open_recording("viztest2", "coordinator", "0", 1, tmp_path, render_at_close=True)
    viz = CoordViz(rec, core, flush_every=4)
    core.on_robot_joined(0, 1)
    beliefs = []
    for k in range(12):
        ms = [Measurement(id=(0, k), robot=0, target=2, sensor="accurate", z=k % 2, condition=0, k=k, t=k * 0.1)] \
            if k in (1, 5, 6) else []
        core.on_report(Report(k=k, robot=0, incarnation=1, pose=(27.0, 2.0, 0.0), vel=(0.0, 0.0), mode="exploit",
                              distance=0.0, new_obstacles=[], new_targets=[], measurements=ms))
        plan = core.make_plan(k)
        b = next(pt.belief for pt in plan.targets if pt.id == 2)
        if not beliefs or beliefs[-1][1] != b:
            beliefs.append((k, b))
        viz.log_tick(k, plan, core.drain_events())
    viz.flush()
    close_recording(rec)
    ents = read_entities(tmp_path / "rrd" / "coordinator-0-1.rrd")
    got = []
    for batch in ents["/coordinator/beliefs/2"]:
        if "BarChart:values" not in batch.schema.names:
            continue
        for tick, vals in zip(batch.column("tick").to_pylist(), batch.column("BarChart:values").to_pylist(),
                              strict=True):
            got.append((tick, tuple(vals[0]["buffer"])))
    assert [k for k, _ in sorted(got)] == [k for k, _ in beliefs] == [0, 1, 5, 6]
    for (_, g), (_, b) in zip(sorted(got), beliefs, strict=True):
        assert np.allclose(g, b)
    # the Beliefs view's bars: a row per change too, each class's bar from the baseline to b·HEIGHT
    from hysense.recorder.beliefs import HEIGHT, STROKE, STROKES

    bars = []
    for batch in ents["/coordinator/belief_bars/2"]:
        if "LineStrips2D:strips" in batch.schema.names:
            for tick, strips in zip(batch.column("tick").to_pylist(), batch.column("LineStrips2D:strips").to_pylist(),
                                    strict=True):
                bars.append((tick, [abs(s[0][1] - s[1][1]) + 2 * STROKE for s in strips[::STROKES]]))
    assert [k for k, _ in sorted(bars)] == [0, 1, 5, 6]
    for (_, hs), (_, b) in zip(sorted(bars), beliefs, strict=True):
        drawn = [v * HEIGHT for v in b if v * HEIGHT > 2 * STROKE]  # (a belief too small: its label only)
        assert np.allclose(hs, drawn, atol=1e-5)
    assert "/coordinator/belief_bars/2/axes" in ents
    # no robot moved: the per-metre metric is 0 on every tick (never a division by zero)
    rows = [b for b in ents["/metrics/classified_per_metre"] if "Scalars:scalars" in b.schema.names]
    vals = np.concatenate([np.concatenate(b.column("Scalars:scalars").to_pylist()) for b in rows])
    assert len(vals) == 12 and np.all(vals == 0)

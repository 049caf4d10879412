"""The agent's records (agents/viz.py) as drawn by the recorder: positions, trajectory and mode, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hysense.agents.automaton import EXPLOIT, EXPLORE, Decision
from hysense.agents.tree import LocalTree
from hysense.agents.viz import MAX_TRAJ, AgentViz
from hysense.runtime.recording import close_recording, open_recording


def _dec(mode: str, events: tuple[str, ...] = ()) -> Decision:
    return Decision(v=1.0, w=0.0, mode=mode, goal=None, avoiding=False, rotating=False, tree_updated=False,
                    events=events)


def _rows(path: Path, entity: str, column: str) -> list[tuple[int, object]]:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if str(chunk.entity_path) != entity:
            continue
        b = chunk.to_record_batch()
        if column in b.schema.names:
            out += list(zip(b.column("tick").to_pylist(), b.column(column).to_pylist(), strict=True))
    return sorted(out, key=lambda r: r[0])


def test_positions_trajectory_and_mode_rows(tmp_path: Path) -> None:
    rec = open_recording("agentviz", "agent", "3", 1, tmp_path, render_at_close=True)
    viz = AgentViz(rec, 3, every=5)
    tree = LocalTree()
    for k in range(47):  # 47 ticks: positions at the 5th, 10th, … tick, trajectories at the 20th, 40th
        mode = EXPLORE if k < 30 else EXPLOIT
        viz.tick((float(k), 2.0 * k, 0.0), _dec(mode, ("hit",) if k == 33 else ()), tree, None, k=k, t=0.1 * k)
    viz.flush()
    close_recording(rec)
    f = tmp_path / "rrd" / "agent-3-1.rrd"
    pos = _rows(f, "/robots/3/position", "Points2D:positions")
    assert [k for k, _ in pos] == list(range(4, 47, 5))
    for k, p in pos:
        assert np.allclose(p, [[k, 2.0 * k]])
    traj = _rows(f, "/robots/3/trajectory", "LineStrips2D:strips")
    assert [k for k, _ in traj] == [19, 39]
    assert np.allclose(traj[-1][1][0], [(i, 2.0 * i) for i in range(40)])
    modes = _rows(f, "/robots/3/mode", "TextLog:text")
    assert modes == [(0, ["r3 explore"]), (30, ["r3 exploit"]), (33, ["r3 exploit: hit"])]


def test_trajectory_is_decimated_like_before() -> None:
    viz = AgentViz(None, 0)
    n = 2 * MAX_TRAJ + 1
    for i in range(n + 10):
        viz.tick((float(i), 0.0, 0.0), _dec(EXPLORE), LocalTree(), None)
    xs = [float(i) for i in range(n)][::2] + [float(i) for i in range(n, n + 10)]
    assert viz.traj.dtype == np.float32 and np.array_equal(viz.traj[:, 0], np.array(xs, dtype=np.float32))

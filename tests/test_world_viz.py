"""The world's records (world/viz.py) as the recorder draws them (recorder/render.py), read back with RrdReader."""

from __future__ import annotations

import numpy as np
import pytest

from hysense.runtime.recording import close_recording, open_recording
from hysense.runtime.scenario import load_scenario
from hysense.world.sim import WorldSim
from hysense.world.viz import WorldViz
from tests.helpers import REPO


def test_recording_holds_the_scene_poses_scans_fovs_and_truth(tmp_path):
    rr_chunk = pytest.importorskip("rerun.chunk")
    sc = load_scenario(REPO / "scenarios" / "paper.toml", seed=2)
    sim = WorldSim(sc)
    rec = open_recording("vizrun", "world", "0", 1, tmp_path, render_at_close=True)
    viz = WorldViz(rec, sc, flush_every=7, fov_every=5)
    viz.static()
    viz.truth_static(sim.model.conditions)
    poses = []
    for k in range(23):
        sim.sense([0, 2])  # robot 1's agent is gone: no scan, but its pose is logged
        p = sim.poses()
        poses.append(p.copy())
        viz.tick(k, sim.t, p, sim.last.ranges, sim.last.robots, sim.geom.angles, sim.last_measurements)
        sim.step({0: (0.8, 0.3), 1: (0.5, -0.2), 2: (1.0, 0.0)})
    viz.flush()
    viz.truth(sim.truth())
    close_recording(rec)
    path = tmp_path / "rrd" / "world-0-1.rrd"
    chunks = list(rr_chunk.RrdReader(str(path)).stream())
    by_entity: dict[str, list] = {}
    for ch in chunks:
        by_entity.setdefault(str(ch.entity_path).lstrip("/"), []).append(ch.to_record_batch())
    for e in ("world/map", "world/obstacles", "world/targets", "truth/targets", "truth/summary",
              "world/robots/0", "world/robots/1", "world/robots/2", "world/scan/0", "world/fov/0"):
        assert e in by_entity, (e, sorted(by_entity))
    # robot poses: one Arrows2D per tick at the true position, pointing along the heading
    rows = {}
    for rb in by_entity["world/robots/1"]:
        if "tick" not in rb.schema.names:
            continue
        for k, o, v in zip(rb.column("tick").to_pylist(), rb.column("Arrows2D:origins").to_pylist(),
                           rb.column("Arrows2D:vectors").to_pylist(), strict=True):
            rows[k] = (o[0], v[0])
    assert sorted(rows) == list(range(23))
    for k, (o, v) in rows.items():
        assert np.allclose(o, poses[k][1, :2], atol=1e-4)
        assert np.isclose(np.arctan2(v[1], v[0]), poses[k][1, 2], atol=1e-4)
    # scans: 16 segments per tick from the robot, ending at the measured range
    scan = [rb for rb in by_entity["world/scan/0"] if "tick" in rb.schema.names]
    strips = [s for rb in scan for s in rb.column("LineStrips2D:strips").to_pylist()]
    assert len(strips) == 23 and all(len(s) == 16 for s in strips)
    # the FOV outlines every 5 ticks: G and one reduced FOV per target band
    fov = [rb for rb in by_entity["world/fov/0"] if "tick" in rb.schema.names]
    ticks = [k for rb in fov for k in rb.column("tick").to_pylist()]
    assert ticks == [0, 5, 10, 15, 20]
    per_tick = [len(s) for rb in fov for s in rb.column("LineStrips2D:strips").to_pylist()]
    assert per_tick == [1 + len({t.z_range for t in sc.targets})] * 5
    # the report's reader gets the same tracks back
    from hysense.recorder.report import read_tracks_rrd

    tracks = read_tracks_rrd(path)
    assert set(tracks) == {0, 1, 2}
    assert np.allclose(tracks[2].pose[:, :2], np.array(poses)[:, 2, :2], atol=1e-4)


def test_ray_ends_of_buffered_ticks_equal_the_per_tick_computation() -> None:
    """The scan's ray ends, computed by the recorder for a batch of frames at once, equal those of the
    per-tick computation to the bit (a robot that did not sense: its rays end where it stands)."""
    from hysense.recorder.render import _ray_ends

    rng = np.random.default_rng(0)
    T, N, n = 9, 4, 16
    angles = np.linspace(-1.0, 1.0, n)
    P = rng.uniform(0, 10, (T, N, 3))
    R = rng.uniform(0, 5, (T, N, n))
    want, buffered = [], np.full_like(R, np.nan)
    for k in range(T):
        robots = np.sort(rng.choice(N, size=int(rng.integers(0, N + 1)), replace=False))
        ends = np.repeat(P[k][:, None, :2].astype(np.float32), n, axis=1)
        for i in robots:
            a = P[k, i, 2] + angles
            ends[i, :, 0] = P[k, i, 0] + R[k, i] * np.cos(a)
            ends[i, :, 1] = P[k, i, 1] + R[k, i] * np.sin(a)
            buffered[k, i] = R[k, i]
        want.append(ends)
    got = _ray_ends(P, buffered, angles)
    assert got.dtype == np.float32 and np.array_equal(got, np.stack(want))

"""``hysense report``: Fig. 7 of one run from result.json, scenario.json, the recording and the logs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hysense.recorder import report
from hysense.recorder.report import (
    MeasurementRec,
    Track,
    accurate_footprints,
    heading_from_motion,
    read_measurement_logs,
    read_tracks_npz,
    read_tracks_rrd,
    target_verdicts,
)
from hysense.runtime.fov import fov_polygon_world, reduced_fov, to_local
from hysense.runtime.messages import AgentLog, Measurement
from hysense.runtime.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
PAPER = REPO / "scenarios" / "paper.toml"


def _paths(scen) -> dict[int, np.ndarray]:
    """Robot 0 drives straight east from its start, robot 1 straight north; 40 ticks."""
    out = {}
    for i, (x0, y0, _) in enumerate(scen.starts[:2]):
        s = np.linspace(0.0, 4.0, 40)
        out[i] = (
            np.column_stack([x0 + s, np.full(40, y0)])
            if i == 0
            else np.column_stack([np.full(40, x0), y0 + s])
        )
    return out


def _write_rrd(path: Path, paths: dict[int, np.ndarray]) -> None:
    """Robot 0 as world/viz.py logs it (``world/robots/{id}``: Arrows2D columns, origin = position,
    vector = heading, here always north); robot 1 as plain points (its heading is left to the motion)."""
    import rerun as rr

    rec = rr.RecordingStream("hysense", recording_id="test-report")
    rec.save(str(path))
    for k0 in (0, 20):  # two flushes of 20 ticks
        ks = list(range(k0, k0 + 20))
        idx = [rr.TimeColumn("tick", sequence=ks), rr.TimeColumn("sim_time", duration=[0.1 * k for k in ks])]
        xy = paths[0][k0 : k0 + 20]
        vec = np.tile([[0.0, 0.6]], (20, 1))
        rec.send_columns("world/robots/0", indexes=idx, columns=rr.Arrows2D.columns(origins=xy, vectors=vec))
        for k in ks:
            rec.set_time("tick", sequence=k)
            rec.log("world/robots/1", rr.Points2D([paths[1][k]], radii=0.3))
            rec.log("world/scan/0", rr.LineStrips2D([[[0, 0], [1, 1]]]))  # other entities are ignored
    rec.flush()
    rec.disconnect()


def _write_log(state: Path, robot: int, batches: list[list[Measurement]]) -> None:
    """As agents/log.py persists it: one AgentLog record per append."""
    state.mkdir(parents=True, exist_ok=True)
    with open(state / f"agent-{robot}.msgpack", "wb") as fh:
        for ms in batches:
            fh.write(AgentLog(robot=robot, incarnation=1, measurements=ms, obstacles=[], targets=[]).encode())
        fh.write(
            AgentLog(robot=robot, incarnation=1, measurements=batches[0], obstacles=[], targets=[]).encode()[
                :9
            ]
        )


def _meas(robot: int, seq: int, target: int, sensor: str, k: int) -> Measurement:
    return Measurement(
        id=(robot, seq), robot=robot, target=target, sensor=sensor, z=1, condition=0, k=k, t=0.1 * k
    )


def _run_dir(tmp_path: Path) -> tuple[Path, object]:
    scen = load_scenario(PAPER, seed=4, overrides=["robots.count=2"])
    rd = tmp_path / "run"
    rd.mkdir()
    scen.write_json(rd / "scenario.json")
    beliefs = {str(t.id): [1 / 3, 1 / 3, 1 / 3] for t in scen.targets}
    beliefs["0"] = [0.97, 0.02, 0.01]  # classified, correct
    beliefs["1"] = [0.01, 0.02, 0.97]  # classified, wrong
    beliefs["2"] = [0.2, 0.7, 0.1]  # not classified
    truth = {str(t.id): t.true_class for t in scen.targets}
    truth["0"], truth["1"] = 0, 1
    result = {
        "beliefs": beliefs,
        "true_classes": truth,
        "eta": 0.012,
        "W1": 1,
        "distance": 8.0,
        "policy": "info",
        "known_targets": "all",
    }
    (rd / "result.json").write_text(json.dumps(result))
    paths = _paths(scen)
    _write_rrd(rd / "run.rrd", paths)
    # robot 0 reports the same measurement twice (a re-report after a coordinator restart): counted once
    _write_log(
        rd / "state",
        0,
        [[_meas(0, 0, 6, "accurate", 10), _meas(0, 1, 6, "wide", 10)], [_meas(0, 0, 6, "accurate", 10)]],
    )
    _write_log(rd / "state", 1, [[_meas(1, 0, 1, "accurate", 25)], [_meas(1, 1, 11, "accurate", 39)]])
    return rd, scen


def test_tracks_come_from_the_worlds_robot_entities(tmp_path: Path) -> None:
    rd, scen = _run_dir(tmp_path)
    tracks = read_tracks_rrd(rd / "run.rrd")
    assert sorted(tracks) == [0, 1]
    paths = _paths(scen)
    for i, tr in tracks.items():
        assert list(tr.k) == list(range(40))
        np.testing.assert_allclose(tr.pose[:, :2], paths[i], atol=1e-5)  # float32 in the recording
        assert tr.length() == pytest.approx(4.0, abs=1e-4)
    np.testing.assert_allclose(tracks[0].pose[:, 2], math.pi / 2)  # the logged arrow, not the motion (east)
    np.testing.assert_allclose(tracks[1].pose[:, 2], math.pi / 2, atol=1e-6)  # from the motion (north)


def test_heading_from_motion_and_pose_lookup() -> None:
    xy = np.array([[0, 0], [1, 0], [1, 0], [1, 1], [0, 1]], dtype=float)  # east, stand, north, west
    np.testing.assert_allclose(heading_from_motion(xy), [0, 0, math.pi / 2, math.pi, math.pi])
    assert heading_from_motion(np.zeros((1, 2))).tolist() == [0.0]
    tr = Track(0, np.array([2, 5, 9]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float))
    assert tr.at(5)[0] == 1 and tr.at(8)[0] == 1 and tr.at(100)[0] == 2 and tr.at(0)[0] == 0


def test_measurements_from_the_agents_logs(tmp_path: Path) -> None:
    rd, _ = _run_dir(tmp_path)
    ms = read_measurement_logs(rd / "state")
    assert ms == [
        MeasurementRec(0, 6, "accurate", 10),
        MeasurementRec(0, 6, "wide", 10),
        MeasurementRec(1, 1, "accurate", 25),
        MeasurementRec(1, 11, "accurate", 39),
    ]


def test_footprints_are_the_reduced_fov_at_the_measuring_pose(tmp_path: Path) -> None:
    rd, scen = _run_dir(tmp_path)
    tracks = read_tracks_rrd(rd / "run.rrd")
    ms = read_measurement_logs(rd / "state") + [MeasurementRec(7, 0, "accurate", 3)]  # unknown robot: skipped
    feet = accurate_footprints(scen, tracks, ms)
    assert [(r, t) for r, t, _ in feet] == [(0, 6), (1, 1), (1, 11)]  # accurate ones only
    bands = {t.id: t.z_range for t in scen.targets}
    for (r, t, poly), k in zip(feet, (10, 25, 39), strict=True):
        pose = tracks[r].at(k)
        np.testing.assert_allclose(poly, fov_polygon_world(reduced_fov(scen.accurate, bands[t]), pose))
        local = to_local(pose, poly)
        assert local[:, 0].mean() > 0.5  # the footprint lies ahead of the robot
    # grounded and airborne targets have different reduced FOVs (Fig. 4)
    assert bands[6] != bands[1]
    assert not np.allclose(
        to_local(tracks[0].at(10), feet[0][2]).mean(0), to_local(tracks[1].at(25), feet[1][2]).mean(0)
    )


def test_target_verdicts() -> None:
    v = target_verdicts(
        {"0": [0.97, 0.02, 0.01], "1": [0.01, 0.02, 0.97], "2": [0.2, 0.7, 0.1], "3": []},
        {"0": 0, "1": 1, "2": 1},
        tau=0.95,
    )
    assert v[0] == (0, 0.97, "correct") and v[1] == (2, 0.97, "wrong") and v[2] == (1, 0.7, "open")
    assert 3 not in v


def test_report_command_draws_paths_png(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rd, _ = _run_dir(tmp_path)
    assert report.main([str(rd)]) == 0
    out = capsys.readouterr().out
    assert "2 robots from run.rrd" in out and "3 accurate-FOV footprints of 3 accurate measurements" in out
    png = (rd / "paths.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_report_prefers_a_trajectory_file_and_refuses_a_non_run(tmp_path: Path, capsys) -> None:
    rd, scen = _run_dir(tmp_path)
    poses = np.zeros((3, 2, 3))
    poses[:, 0, 0] = [1.0, 2.0, 3.0]
    np.savez(rd / "trajectory.npz", k=np.array([0, 5, 10]), poses=poses)
    tracks = read_tracks_npz(rd / "trajectory.npz")
    assert sorted(tracks) == [0, 1] and tracks[0].at(7)[0] == 2.0
    assert report.main([str(rd), "--out", str(tmp_path / "f.png")]) == 0
    assert "from trajectory.npz" in capsys.readouterr().out and (tmp_path / "f.png").exists()
    assert report.main([str(tmp_path / "nothing")]) == 2
    assert "result.json: missing" in capsys.readouterr().err


def test_hysense_report_runs_the_recorders_command(tmp_path: Path) -> None:
    """The launcher does not import the recorder: ``hysense report`` becomes ``python -m hysense.recorder.report``."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hysense.launch", "report", str(tmp_path / "nothing")], cwd=REPO,
                       capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"hysense: {tmp_path / 'nothing' / 'result.json'}: missing "
                                f"(is {tmp_path / 'nothing'} the directory of a `hysense run`?)")


def test_report_draws_the_covered_area_behind_the_paths(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from hysense.runtime import coverage as cov

    rd, _ = _run_dir(tmp_path)
    assert report.main([str(rd), "--out", str(tmp_path / "plain.png")]) == 0
    assert "coverage cells" not in capsys.readouterr().out
    seen = np.zeros((10, 10), dtype=bool)
    seen[2:6, 1:4] = True
    seen[9, 9] = True
    result = json.loads((rd / "result.json").read_text())
    result["coverage_grid"] = {"k": 40, "cell": 5.0, "nx": 10, "ny": 10, "rows": cov.encode_rows(seen)}
    (rd / "result.json").write_text(json.dumps(result))
    assert report.main([str(rd), "--out", str(tmp_path / "cov.png")]) == 0
    assert "13 coverage cells seen by G behind them" in capsys.readouterr().out
    import matplotlib.image as mpimg

    plain, covered = mpimg.imread(tmp_path / "plain.png"), mpimg.imread(tmp_path / "cov.png")
    assert plain.shape == covered.shape
    diff = np.abs(plain[..., :3] - covered[..., :3]).sum(axis=-1) > 0.05
    # the cells tinted green: more green than red where the two images differ
    assert diff.sum() > 1000
    assert (covered[diff][:, 1] >= covered[diff][:, 0]).mean() > 0.9


def test_tracks_from_a_batched_robots_entity(tmp_path: Path) -> None:
    """The world may log every robot at once on ``world/robots`` (instance i = robot i)."""
    import rerun as rr

    path = tmp_path / "batch.rrd"
    rec = rr.RecordingStream("hysense", recording_id="test-batch")
    rec.save(str(path))
    for k in range(0, 30, 3):
        rec.set_time("tick", sequence=k)
        xy = [[1.0 + 0.1 * k, 2.0], [5.0, 6.0 - 0.1 * k], [9.0, 9.0]]
        rec.log("world/robots", rr.Points2D(xy))
        rec.log("world/robots/heading", rr.Arrows2D(origins=xy, vectors=[[1, 0], [0, -1], [-1, 0]]))
    rec.flush()
    rec.disconnect()
    tracks = read_tracks_rrd(path)
    assert sorted(tracks) == [0, 1, 2]
    assert list(tracks[1].k) == list(range(0, 30, 3))
    np.testing.assert_allclose(tracks[0].at(7)[:2], [1.6, 2.0], atol=1e-5)
    np.testing.assert_allclose([tracks[i].pose[0, 2] for i in range(3)], [0.0, -math.pi / 2, math.pi])

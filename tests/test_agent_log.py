"""The measurement log: idempotent, persisted append-only, reloaded after a restart (even a kill)."""

from __future__ import annotations

from pathlib import Path

from agents.log import MeasurementLog, log_path
from runtime.messages import AgentLog, Measurement, ObstacleInfo, TargetInfo


def _m(seq: int, robot: int = 2) -> Measurement:
    return Measurement(id=(robot, seq), robot=robot, target=seq % 3, sensor="accurate" if seq % 2 else "wide",
                       z=seq % 3, condition=seq % 2, k=10 * seq, t=float(seq))


OB = ObstacleInfo(id=4, polygon=[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)])
TG = TargetInfo(id=9, polygon=[(5.0, 5.0), (6.0, 5.0), (6.0, 6.0)], z_range=(0.0, 1.0))


def test_log_is_idempotent_and_snapshots_everything() -> None:
    log = MeasurementLog(2)
    assert log.add([_m(1), _m(2)], [OB], [TG]) == 4
    assert log.add([_m(2), _m(3)], [OB], []) == 1  # only m3 is new
    snap = log.snapshot(incarnation=5)
    assert isinstance(snap, AgentLog) and snap.robot == 2 and snap.incarnation == 5
    assert [m.id for m in snap.measurements] == [(2, 1), (2, 2), (2, 3)]
    back = AgentLog.decode(snap.encode())
    assert list(back.measurements) == list(snap.measurements) and [t.id for t in back.targets] == [9]


def test_restarted_agent_reloads_what_its_predecessor_wrote(tmp_path: Path) -> None:
    path = log_path(tmp_path, 2)
    first = MeasurementLog(2, path)
    first.add([_m(i) for i in range(50)], [OB], [TG], incarnation=1)
    first.add([_m(i) for i in range(40, 60)], incarnation=1)
    first.close()
    second = MeasurementLog(2, path)
    assert set(second.measurements) == {(2, i) for i in range(60)}
    assert set(second.obstacles) == {4} and set(second.targets) == {9}
    second.add([_m(60)], incarnation=2)
    second.close()
    third = MeasurementLog(2, path)
    assert len(third) == 61 and third.dropped_tail == 0
    third.close()


def test_a_record_cut_short_by_a_kill_is_dropped_and_the_rest_kept(tmp_path: Path) -> None:
    path = log_path(tmp_path, 2)
    log = MeasurementLog(2, path)
    log.add([_m(1), _m(2)])
    log.add([_m(3)])
    log.close()
    data = path.read_bytes()
    path.write_bytes(data + AgentLog(robot=2, incarnation=0, measurements=[_m(4)], obstacles=[],
                                     targets=[]).encode()[:-7])  # a write interrupted mid-record
    again = MeasurementLog(2, path)
    assert set(again.measurements) == {(2, 1), (2, 2), (2, 3)}
    assert again.dropped_tail > 0
    again.add([_m(5)])  # appends after the truncated tail, so the file stays readable
    again.close()
    assert set(MeasurementLog(2, path).measurements) == {(2, 1), (2, 2), (2, 3), (2, 5)}

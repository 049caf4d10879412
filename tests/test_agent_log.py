"""The measurement log: idempotent, persisted append-only, reloaded after a restart (even a kill)."""

from __future__ import annotations

from pathlib import Path

from hysense.agents.log import MeasurementLog, log_path
from hysense.runtime.messages import AgentLog, Measurement, ObstacleInfo, TargetInfo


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


def _records(n: int) -> list[bytes]:
    return [AgentLog(robot=2, incarnation=0, measurements=[_m(i)], obstacles=[], targets=[]).encode()
            for i in range(n)]


def test_scan_tells_a_cut_tail_from_a_corrupt_stretch_and_counts_what_it_dropped() -> None:
    from hysense.runtime.agentlog import scan_agent_log

    recs = _records(6)
    whole = b"".join(recs)
    assert scan_agent_log(whole).summary() == {"records": 6, "bytes": len(whole), "cut_tail_bytes": 0,
                                               "corrupt_bytes": 0, "corrupt_stretches": 0}
    cut = scan_agent_log(whole[:-5])  # a kill mid-write: the last record is incomplete
    assert len(cut.records) == 5 and cut.cut_tail == len(recs[-1]) - 5 and cut.clean
    # a wrong byte in the third record's header: the two records after it are read, 1 record's bytes dropped
    bad = bytearray(whole)
    start = len(recs[0]) + len(recs[1])
    bad[start] = 0xC1  # never used by msgpack
    scan = scan_agent_log(bytes(bad))
    assert [r.measurements[0].id[1] for r in scan.records] == [0, 1, 3, 4, 5]
    assert scan.corrupt == [(start, len(recs[2]))] and scan.cut_tail == 0 and not scan.clean
    # a length that claims far more than is there (an array of 2^31 measurements): not a cut tail,
    # since whole records follow it
    bad = bytearray(whole)
    i = bytes(bad).index(b"measurements", start) + len(b"measurements")
    assert bad[i] == 0x91  # fixarray of 1
    bad[i:i + 1] = b"\xdd\x7f\xff\xff\xff"  # array32 of 2^31 − 1
    scan = scan_agent_log(bytes(bad))
    assert [r.measurements[0].id[1] for r in scan.records] == [0, 1, 3, 4, 5]
    assert scan.cut_tail == 0 and scan.corrupt_bytes == len(recs[2]) + 4


def test_a_corrupt_log_is_kept_aside_and_the_agent_goes_on_with_its_whole_records(tmp_path: Path) -> None:
    path = log_path(tmp_path, 2)
    recs = _records(4)
    bad = bytearray(b"".join(recs))
    bad[len(recs[0])] = 0xC1
    path.parent.mkdir(parents=True)
    path.write_bytes(bytes(bad))
    log = MeasurementLog(2, path)
    assert set(log.measurements) == {(2, 0), (2, 2), (2, 3)}
    assert log.dropped_corrupt == len(recs[1]) and log.dropped_tail == 0
    assert path.with_name(path.name + ".corrupt").read_bytes() == bytes(bad)
    log.add([_m(7)])
    log.close()
    again = MeasurementLog(2, path)
    assert set(again.measurements) == {(2, 0), (2, 2), (2, 3), (2, 7)} and again.dropped_corrupt == 0
    again.close()

"""Bad payloads: every kind of bad input to the codec (random bytes, truncated or trailing msgpack,
wrong types, non-finite floats, oversized arrays, missing, unknown or duplicated fields, a wrong
version, broken constraints, deep nesting, bad UTF-8) is refused with a MessageError that names the
key and the field path; large logs round-trip and the codec is safe on many threads."""

from __future__ import annotations

import math
import threading
from typing import Any

import msgpack
import numpy as np
import pytest

from hysense.runtime import messages as m
from hysense.runtime.messages import MessageError
from tests.messagekit import KEY, KINDS, instance, same

# ------------------------------------------------------------------ rejections


def _cmd_map(**changes: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"k": 3, "robot": 0, "incarnation": 1, "v": 0.5, "w": -0.1, "_v": 1}
    d.update(changes)
    return {k: v for k, v in d.items() if v is not _DEL}


_DEL = object()


def _refused(payload: bytes, cls: type[m.Message] = m.Command) -> MessageError:
    with pytest.raises(MessageError) as ei:
        cls.decode(payload, KEY)
    err = ei.value
    assert err.key == KEY and str(err) == f"{KEY}: {err.path or '.'}: {err.reason}"
    return err


def _raw(msg: m.Message) -> dict:
    return msgpack.unpackb(msg.encode(), strict_map_key=False)


def test_random_bytes_refused() -> None:
    rng = np.random.default_rng(5)
    for n in (0, 1, 7, 64, 500):
        for _ in range(20):
            _refused(rng.bytes(n))


def test_truncated_and_trailing_msgpack_refused() -> None:
    payload = m.Command(1, 0, 2, 0.5, 0.1).encode()
    for cut in range(len(payload)):
        _refused(payload[:cut])
    for bad in (payload + b"\x00", payload + payload):
        assert "not msgpack" in _refused(bad).reason
    assert m.Command.decode(payload, KEY) == m.Command(1, 0, 2, 0.5, 0.1)


def test_not_a_map_refused() -> None:
    assert "map" in _refused(msgpack.packb([1, 2, 3])).reason


@pytest.mark.parametrize(("field", "value", "path"), [
    ("v", "fast", ".v"), ("k", 1.5, ".k"), ("k", True, ".k"), ("robot", None, ".robot"),
    ("w", [1.0], ".w"), ("incarnation", 2**63, ".incarnation"), ("incarnation", -2**62 - 1, ".incarnation"),
    ("v", True, ".v"),
])
def test_wrong_types_refused_with_field_path(field: str, value: Any, path: str) -> None:
    err = _refused(msgpack.packb(_cmd_map(**{field: value})))
    assert err.path == path, err


def test_an_int_and_a_float32_are_taken_for_a_float() -> None:
    cmd = m.Command.decode(msgpack.packb(_cmd_map(v=1)), KEY)
    assert cmd.v == 1.0 and type(cmd.v) is float
    single = msgpack.packb(_cmd_map(v=0.5, w=-0.25), use_single_float=True)
    assert b"\xca" in single and m.Command.decode(single, KEY) == m.Command(3, 0, 1, 0.5, -0.25)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_refused(bad: float) -> None:
    err = _refused(msgpack.packb(_cmd_map(v=bad)))
    assert err.path == ".v" and err.reason == f"expected a finite float, got {bad!r}"


def test_non_finite_in_nested_and_f32_fields_refused() -> None:
    obs = instance(m.Observation, np.random.default_rng(3))
    raw = _raw(obs)
    ranges = np.frombuffer(raw["scan_ranges"], dtype="<f4").copy()
    ranges[2] = np.nan
    err = _refused(msgpack.packb({**raw, "scan_ranges": ranges.tobytes()}), m.Observation)
    assert err.path == ".scan_ranges" and "non-finite" in err.reason
    raw["neighbors"][1]["pose"][2] = math.inf
    err = _refused(msgpack.packb(raw), m.Observation)
    assert err.path == ".neighbors[1].pose[2]" and "finite" in err.reason
    state = _raw(instance(m.CoordState, np.random.default_rng(4)))
    next(iter(state["beliefs"].values()))[1] = math.nan  # inside a map: msgspec does not name the key
    err = _refused(msgpack.packb(state), m.CoordState)
    assert err.path == ".beliefs[...][1]" and "finite" in err.reason


def test_oversized_arrays_refused() -> None:
    obs = instance(m.Observation, np.random.default_rng(4))
    raw = _raw(obs)
    huge = np.zeros(m.MAX_LIST + 1, dtype="<f4").tobytes()
    err = _refused(msgpack.packb({**raw, "scan_angles": huge, "scan_ranges": huge}), m.Observation)
    assert err.path == ".scan_angles" and "longer" in err.reason
    raw["neighbors"] = [{"id": 1, "pose": [0.0, 0.0, 0.0]}] * (m.MAX_LIST + 1)
    assert _refused(msgpack.packb(raw), m.Observation).path == ".neighbors"
    raw = _raw(obs)
    raw["seen_obstacles"][0]["polygon"] = [[0.0, 0.0]] * 65  # polygons hold at most 64 vertices
    assert _refused(msgpack.packb(raw), m.Observation).path == ".seen_obstacles[0].polygon"
    raw = _raw(obs)
    raw["seen_obstacles"][0]["polygon"] = [[0.0, 0.0], [1.0, 1.0]]  # and at least 3
    assert _refused(msgpack.packb(raw), m.Observation).path == ".seen_obstacles[0].polygon"
    control = {"_v": 1, "cmd": "shutdown", "reason": "x" * (m.MAX_STR + 1)}
    assert _refused(msgpack.packb(control), m.Control).path == ".reason"
    # a payload bigger than the message's size limit is refused before parsing
    err = _refused(b"\x00" * (m.Command.MAX_SIZE + 1))
    assert "exceeds" in err.reason


def test_f32_length_mismatch_and_odd_bytes_refused() -> None:
    raw = _raw(instance(m.Observation, np.random.default_rng(6)))
    err = _refused(msgpack.packb({**raw, "scan_ranges": raw["scan_ranges"][:-4]}), m.Observation)
    assert err.path == "" and "differ in length" in err.reason
    err = _refused(msgpack.packb({**raw, "scan_ranges": raw["scan_ranges"][:-1]}), m.Observation)
    assert err.path == ".scan_ranges" and "multiple of 4" in err.reason
    err = _refused(msgpack.packb({**raw, "scan_ranges": [1.0, 2.0]}), m.Observation)
    assert err.path == ".scan_ranges" and "bytes" in err.reason


def test_missing_and_unknown_fields_refused() -> None:
    err = _refused(msgpack.packb(_cmd_map(w=_DEL)))
    assert err.path == ".w" and err.reason == "missing field"
    err = _refused(msgpack.packb(_cmd_map(colour="red")))
    assert "unknown field" in err.reason and "colour" in err.reason
    raw = _raw(instance(m.Report, np.random.default_rng(7)))
    del raw["measurements"][0]["sensor"]
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[0].sensor"


@pytest.mark.parametrize(("cls", "field"), [(m.Tick, "mode"), (m.Report, "goal"), (m.Done, "measured"),
                                            (m.Status, "measured"), (m.Control, "reason"), (m.Truth, "held_ticks")])
def test_a_field_with_a_default_must_still_be_sent(cls: type[m.Message], field: str) -> None:
    raw = _raw(instance(cls, np.random.default_rng(8)))
    del raw[field]
    err = _refused(msgpack.packb(raw), cls)
    assert err.path == "." + field and err.reason == "missing field"


def test_a_duplicated_key_does_not_stand_in_for_an_absent_one() -> None:
    """A map of as many entries as the message has keys, one of them twice and "_v" absent."""
    entries = [("k", 3), ("k", 3), ("robot", 0), ("incarnation", 1), ("v", 0.5), ("w", 0.1)]
    payload = bytes([0x80 + len(entries)]) + b"".join(msgpack.packb(a) + msgpack.packb(b) for a, b in entries)
    assert _refused(payload).path == "._v"


@pytest.mark.parametrize("version", [_DEL, 0, 2, "1", True, None, 1.0])
def test_wrong_version_refused(version: Any) -> None:
    err = _refused(msgpack.packb(_cmd_map(_v=version)))
    assert err.path == "._v" and "schema version" in err.reason


def test_enum_and_check_constraints_refused() -> None:
    rep = instance(m.Report, np.random.default_rng(8))
    raw = _raw(rep)
    assert _refused(msgpack.packb({**raw, "mode": "dance"}), m.Report).path == ".mode"
    raw = _raw(rep)
    raw["measurements"][0]["sensor"] = "sonar"
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[0].sensor"
    raw = _raw(rep)
    raw["measurements"][0]["id"][0] = raw["measurements"][0]["robot"] + 1  # id must be (robot, seq)
    err = _refused(msgpack.packb(raw), m.Report)
    assert err.path == ".measurements[0]" and err.reason == "id[0] must equal robot"
    raw = _raw(rep)
    raw["measurements"][1]["z"] = -1  # a class index
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[1].z"
    raw = _raw(rep)
    raw["new_targets"][0]["z_range"] = [2.0, 1.0]
    err = _refused(msgpack.packb(raw), m.Report)
    assert err.path == ".new_targets[0]" and "z_range" in err.reason
    raw = _raw(rep)
    raw["new_targets"][0]["z_range"] = [2.0, 1.0, 3.0]
    assert _refused(msgpack.packb(raw), m.Report).path == ".new_targets[0].z_range"


def test_a_record_checks_itself_when_built_too() -> None:
    with pytest.raises(ValueError, match="id"):
        m.Measurement(id=(1, 0), robot=2, target=0, sensor="wide", z=0, condition=0, k=0, t=0.0)


def test_deep_nesting_refused_without_crash() -> None:
    # {"v": [[[[...1...]]]]}, 100,000 levels deep, written byte by byte
    _refused(b"\x81\xa1v" + b"\x91" * 100_000 + b"\x01")


def test_map_keys_must_have_the_declared_type() -> None:
    raw = _raw(instance(m.Plan, np.random.default_rng(9)))
    raw["assignments"] = {"zero": [1, 2]}
    assert _refused(msgpack.packb(raw), m.Plan).path == ".assignments.<key>"


def test_a_large_agent_log_round_trips() -> None:
    big = m.AgentLog(robot=0, incarnation=1, obstacles=[], targets=[], measurements=[
        m.Measurement(id=(0, i), robot=0, target=i % 7, sensor="wide", z=1, condition=0, k=i, t=0.1 * i)
        for i in range(20_000)])
    payload = big.encode()
    assert len(payload) > m.MAX_BYTES  # over the default limit, within AgentLog's
    assert m.AgentLog.decode(payload, KEY) == big


def test_codec_is_safe_on_many_threads() -> None:
    """Messages encoded and decoded on 4 threads at once, bad ones among them, come out whole."""
    rng = np.random.default_rng(13)
    objs = [instance(c, rng) for c in KINDS for _ in range(3)]
    wires = [(type(o), o.encode()) for o in objs]
    wrong: list[str] = []

    def work(seed: int) -> None:
        r = np.random.default_rng(seed)
        for _ in range(300):
            i = int(r.integers(len(objs)))
            cls, wire = wires[i]
            if r.random() < 0.2:
                try:
                    cls.decode(wire[: len(wire) // 2], KEY)
                    wrong.append(f"{cls.__name__}: half a payload accepted")
                except MessageError:
                    pass
            if objs[i].encode() != wire or not same(cls.decode(wire, KEY), objs[i]):
                wrong.append(cls.__name__)

    threads = [threading.Thread(target=work, args=(s,)) for s in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert wrong == []


def test_a_string_that_is_not_utf8_is_refused_as_a_message_error() -> None:
    """msgspec raises UnicodeDecodeError for such a string; the codec refuses it like any bad payload."""
    import msgpack

    good = m.Command(k=1, robot=0, incarnation=1, v=0.1, w=0.0).encode()
    raw = msgpack.unpackb(good)
    bad = msgpack.packb({**raw, "_v": 1}).replace(b"\xa1v", b"\xa1\xff", 1)  # the key "v" becomes b"\xff"
    with pytest.raises(m.MessageError, match="UTF-8"):
        m.Command.decode(bad, "hs/r/robot/0/cmd")

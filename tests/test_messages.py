"""The wire codec: every message kind round-trips, matches the layout docs/PROTOCOL.md documents (read
with the plain ``msgpack`` package), and every kind of bad payload is refused with a MessageError that
names the key and the field path."""

from __future__ import annotations

import math
import re
import threading
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import msgpack
import msgspec
import numpy as np
import pytest

from hysense.runtime import messages as m
from hysense.runtime.messages import ALL_MESSAGES, F32, MessageError

KEY = "hs/r1/robot/0/cmd"
PROTOCOL = Path(__file__).resolve().parent.parent / "docs" / "PROTOCOL.md"


def _subclasses(base: type) -> list[type]:
    out, todo = [], [base]
    while todo:
        for c in todo.pop().__subclasses__():
            out.append(c)
            todo.append(c)
    return out


# every wire message kind, so that a new one cannot be forgotten (the recording's records, which use the
# same codec in runtime/records.py, are tested in tests/test_recording.py)
KINDS = [c for c in _subclasses(m.Message) if c.__module__ == m.__name__]
RECORDS = [c for c in _subclasses(m.Record) if not issubclass(c, m.Message) and c.__module__ == m.__name__]


def test_all_messages_lists_every_kind() -> None:
    assert sorted(c.__name__ for c in KINDS) == sorted(c.__name__ for c in ALL_MESSAGES)


# ------------------------------------------------------------------ a generator of valid instances


def _value(tp: Any, rng: np.random.Generator) -> Any:
    """A random valid value of field type ``tp`` (lists of 3 so that polygons are polygons)."""
    if tp is float:
        return float(rng.uniform(-100, 100))
    if tp is int:
        return int(rng.integers(0, 1000))
    if tp is str:
        return "s" + str(int(rng.integers(0, 99)))
    if tp is bool:
        return bool(rng.integers(0, 2))
    if tp is F32:
        return rng.uniform(0, 10, size=7).astype("<f4")
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return _instance(tp, rng)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return args[int(rng.integers(0, len(args)))]
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)][0]
        return None if rng.random() < 0.3 else _value(inner, rng)
    if origin is tuple:
        return tuple(_value(a, rng) for a in args)
    if origin is list:
        return [_value(args[0], rng) for _ in range(3)]
    if origin is dict:
        return {_value(args[0], rng): _value(args[1], rng) for _ in range(3)}
    raise TypeError(f"no generator for {tp!r}")


def _instance(cls: type, rng: np.random.Generator) -> Any:
    hints = typing.get_type_hints(cls)  # without the Annotated bounds
    vals = {name: _value(hints[name], rng) for name in cls.__struct_fields__}
    if "z_range" in vals:  # [low, high]
        vals["z_range"] = tuple(sorted(vals["z_range"]))
    if cls is m.Measurement:
        vals["id"] = (vals["robot"], vals["id"][1])
    if cls is m.Coverage:  # rows of run lengths that add up to nx, one per row of the grid
        vals.update(nx=3, ny=3, rows=[[1, 2], [0, 3], [3]])
    if "scan_angles" in vals:
        vals["scan_ranges"] = rng.uniform(0, 10, size=len(vals["scan_angles"])).astype("<f4")
    return cls(**vals)


def _same(a: Any, b: Any) -> bool:
    """Equality of exactly the same types (a list is not a tuple, an int not a float), with float32
    arrays compared by value (``==`` on a Struct holding arrays is ambiguous)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and np.array_equal(a, b)
    if type(a) is not type(b):
        return False
    if isinstance(a, msgspec.Struct):
        return all(_same(getattr(a, f), getattr(b, f)) for f in a.__struct_fields__)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    return bool(a == b)


@pytest.mark.parametrize("cls", KINDS, ids=lambda c: c.__name__)
def test_decoded_equals_encoded(cls: type[m.Message]) -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        msg = _instance(cls, rng)
        payload = msg.encode()
        back = cls.decode(payload, KEY)
        assert _same(msg, back), (msg, back)
        if cls is not m.Observation:  # (arrays have no truth value)
            assert back == msg
        assert back.encode() == payload  # decoding then encoding is the identity on the wire
        for given in (bytearray(payload), memoryview(payload)):
            assert _same(cls.decode(given, KEY), msg)


def test_a_list_changed_in_place_is_encoded_as_it_is_now() -> None:
    tick = m.Tick(k=1, t=0.1, robots_live=[0, 1])
    first = tick.encode()
    tick.robots_live.append(2)
    assert m.Tick.decode(tick.encode()).robots_live == [0, 1, 2] != m.Tick.decode(first).robots_live


def test_messages_are_immutable() -> None:
    cmd = m.Command.decode(m.Command(1, 0, 2, 0.5, 0.1).encode(), KEY)
    with pytest.raises(AttributeError):
        cmd.v = 3.0  # type: ignore[misc]
    for cls in KINDS + RECORDS:
        assert cls.__struct_config__.frozen and cls.__struct_config__.forbid_unknown_fields, cls


def test_every_array_and_map_is_bounded_and_records_have_no_defaults() -> None:
    """msgspec would take arrays of any length, and fill in an absent field that has a default."""
    def walk(tp: Any, where: str) -> None:
        if typing.get_origin(tp) is Annotated:
            inner, *meta = typing.get_args(tp)
            if typing.get_origin(inner) in (list, dict):
                assert any(isinstance(x, msgspec.Meta) and x.max_length for x in meta), where
            for a in typing.get_args(inner):
                walk(a, where)
            return
        assert typing.get_origin(tp) not in (list, dict), f"{where}: unbounded {tp}"
        for a in typing.get_args(tp):
            walk(a, where)

    for cls in KINDS + RECORDS:
        for name, tp in typing.get_type_hints(cls, include_extras=True).items():
            if name in cls.__struct_fields__:
                walk(tp, f"{cls.__name__}.{name}")
    for cls in RECORDS:
        assert cls.__struct_defaults__ == (), cls


def test_encoding_refuses_what_has_no_wire_form() -> None:
    obs = _instance(m.Observation, np.random.default_rng(2))
    for bad in (np.zeros((2, 2), "<f4"), np.arange(3)):  # 2-D, ints
        with pytest.raises(TypeError):
            msgspec.structs.replace(obs, scan_angles=bad, scan_ranges=bad).encode()
    # numpy scalars travel as the Python numbers they are
    cmd = m.Command(k=np.int64(3), robot=0, incarnation=1, v=np.float32(0.5), w=np.float64(0.25))  # type: ignore[arg-type]
    assert msgpack.unpackb(cmd.encode()) == {"_v": 1, "k": 3, "robot": 0, "incarnation": 1, "v": 0.5, "w": 0.25}


# ------------------------------------------------------------------ the layout of docs/PROTOCOL.md


def _documented() -> dict[str, list[tuple[str, str]]]:
    """Name -> [(field, type)] from every field table of PROTOCOL.md §4."""
    text = PROTOCOL.read_text()
    section = text[text.index("## 4. Messages"):text.index("## 5. ")]
    out: dict[str, list[tuple[str, str]]] = {}
    name = None
    for line in section.splitlines():
        head = re.match(r"#{3,4} (\w+)", line)
        if head:
            name = head[1]
        elif line.startswith("| ") and name and not line.startswith("| field"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            out.setdefault(name, []).append((cells[0], cells[1].replace("\\|", "|")))
    return out


def _split_top(s: str) -> list[str]:
    parts, depth, cur = [], 0, ""
    for ch in s:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    return [*parts, cur.strip()]


def _check_value(v: Any, t: str, doc: dict[str, list[tuple[str, str]]], path: str) -> None:
    """``v`` (as plain msgpack gives it) has the documented type ``t``."""
    if t.endswith("| nil"):
        if v is None:
            return
        t = t[:-len("| nil")].strip()
    if t.startswith("enum"):
        assert type(v) is str and v in re.findall(r"`([^`]*)`", t), (path, v, t)
    elif t in ("int", "int ≥ 0"):
        assert type(v) is int and abs(v) <= 2**62 and (t == "int" or v >= 0), (path, v)
    elif t == "float":
        assert type(v) is float and math.isfinite(v), (path, v)
    elif t == "str":
        assert type(v) is str, (path, v)
    elif t == "bool":
        assert type(v) is bool, (path, v)
    elif t == "f32[]":
        assert type(v) is bytes and len(v) % 4 == 0, (path, v)
    elif t.startswith("list[") and t.endswith("]"):
        assert type(v) is list, (path, v)
        for i, x in enumerate(v):
            _check_value(x, t[5:-1], doc, f"{path}[{i}]")
    elif t.startswith("map "):
        kt, vt = t[4:].split(" → ", 1)
        assert type(v) is dict, (path, v)
        for k, x in v.items():
            _check_value(k, kt, doc, f"{path}.<key>")
            _check_value(x, vt, doc, f"{path}[{k!r}]")
    elif t.startswith("["):
        parts = _split_top(t[1:-1])
        assert type(v) is list and len(v) == len(parts), (path, v, t)
        for i, (x, pt) in enumerate(zip(v, parts, strict=True)):
            _check_value(x, pt, doc, f"{path}[{i}]")
    elif t in doc:  # a record, or a message nested in another (a Plan's KnownMap), "_v" and all
        nested = type(v) is dict and t in {c.__name__ for c in KINDS}
        assert not nested or v.pop(m.VERSION_KEY, None) == m.SCHEMA_VERSION, (path, t)
        _check_map(v, doc[t], doc, path)
    else:
        raise AssertionError(f"{path}: PROTOCOL.md type {t!r} unknown to this test")


def _check_map(v: Any, fields: list[tuple[str, str]], doc: dict[str, list[tuple[str, str]]], path: str) -> None:
    assert type(v) is dict and list(v) == [f for f, _ in fields], (path, list(v), fields)
    for f, t in fields:
        _check_value(v[f], t, doc, f"{path}.{f}")


def test_protocol_documents_every_kind_and_record_with_its_fields() -> None:
    doc = _documented()
    for cls in KINDS + RECORDS:
        assert cls.__name__ in doc, f"PROTOCOL.md has no table for {cls.__name__}"
        assert [f for f, _ in doc[cls.__name__]] == list(cls.__struct_fields__), cls.__name__
    assert set(doc) == {c.__name__ for c in KINDS + RECORDS}


@pytest.mark.parametrize("cls", KINDS, ids=lambda c: c.__name__)
def test_wire_layout_is_the_documented_one(cls: type[m.Message]) -> None:
    """Read with the plain msgpack package: a map with "_v" = 1 first, then the documented fields in
    order, each of its documented type (nested records as maps, tuples as arrays, f32[] as bin)."""
    doc = _documented()
    rng = np.random.default_rng(3)
    for _ in range(5):
        raw = msgpack.unpackb(_instance(cls, rng).encode(), strict_map_key=False)
        assert type(raw) is dict and list(raw)[0] == m.VERSION_KEY and raw.pop(m.VERSION_KEY) == 1
        assert type(cls.VERSION) is int
        _check_map(raw, doc[cls.__name__], doc, cls.__name__)


def test_f32_travels_as_little_endian_bin() -> None:
    obs = _instance(m.Observation, np.random.default_rng(2))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    assert raw["scan_ranges"] == np.asarray(obs.scan_ranges, dtype="<f4").tobytes()
    back = m.Observation.decode(obs.encode())
    assert back.scan_ranges.dtype == np.dtype("<f4") and not back.scan_ranges.flags.writeable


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
    obs = _instance(m.Observation, np.random.default_rng(3))
    raw = _raw(obs)
    ranges = np.frombuffer(raw["scan_ranges"], dtype="<f4").copy()
    ranges[2] = np.nan
    err = _refused(msgpack.packb({**raw, "scan_ranges": ranges.tobytes()}), m.Observation)
    assert err.path == ".scan_ranges" and "non-finite" in err.reason
    raw["neighbors"][1]["pose"][2] = math.inf
    err = _refused(msgpack.packb(raw), m.Observation)
    assert err.path == ".neighbors[1].pose[2]" and "finite" in err.reason
    state = _raw(_instance(m.CoordState, np.random.default_rng(4)))
    next(iter(state["beliefs"].values()))[1] = math.nan  # inside a map: msgspec does not name the key
    err = _refused(msgpack.packb(state), m.CoordState)
    assert err.path == ".beliefs[...][1]" and "finite" in err.reason


def test_oversized_arrays_refused() -> None:
    obs = _instance(m.Observation, np.random.default_rng(4))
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
    raw = _raw(_instance(m.Observation, np.random.default_rng(6)))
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
    raw = _raw(_instance(m.Report, np.random.default_rng(7)))
    del raw["measurements"][0]["sensor"]
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[0].sensor"


@pytest.mark.parametrize(("cls", "field"), [(m.Tick, "mode"), (m.Report, "goal"), (m.Done, "measured"),
                                            (m.Status, "measured"), (m.Control, "reason"), (m.Truth, "held_ticks")])
def test_a_field_with_a_default_must_still_be_sent(cls: type[m.Message], field: str) -> None:
    raw = _raw(_instance(cls, np.random.default_rng(8)))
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
    rep = _instance(m.Report, np.random.default_rng(8))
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
    raw = _raw(_instance(m.Plan, np.random.default_rng(9)))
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
    objs = [_instance(c, rng) for c in KINDS for _ in range(3)]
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
            if objs[i].encode() != wire or not _same(cls.decode(wire, KEY), objs[i]):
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

"""The wire codec: every message kind round-trips (its encoding is what it holds now, it cannot be
changed, every array and map is bounded) and matches the layout docs/PROTOCOL.md documents (read with
the plain ``msgpack`` package). Bad payloads: tests/test_message_rejections.py."""

from __future__ import annotations

import math
import re
import typing
from pathlib import Path
from typing import Annotated, Any

import msgpack
import msgspec
import numpy as np
import pytest

from hysense.runtime import messages as m
from hysense.runtime.messages import ALL_MESSAGES
from tests.messagekit import KEY, KINDS, RECORDS, instance, same

PROTOCOL = Path(__file__).resolve().parent.parent / "docs" / "PROTOCOL.md"


def test_all_messages_lists_every_kind() -> None:
    assert sorted(c.__name__ for c in KINDS) == sorted(c.__name__ for c in ALL_MESSAGES)


@pytest.mark.parametrize("cls", KINDS, ids=lambda c: c.__name__)
def test_decoded_equals_encoded(cls: type[m.Message]) -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        msg = instance(cls, rng)
        payload = msg.encode()
        back = cls.decode(payload, KEY)
        assert same(msg, back), (msg, back)
        if cls is not m.Observation:  # (arrays have no truth value)
            assert back == msg
        assert back.encode() == payload  # decoding then encoding is the identity on the wire
        for given in (bytearray(payload), memoryview(payload)):
            assert same(cls.decode(given, KEY), msg)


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
    obs = instance(m.Observation, np.random.default_rng(2))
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
        raw = msgpack.unpackb(instance(cls, rng).encode(), strict_map_key=False)
        assert type(raw) is dict and list(raw)[0] == m.VERSION_KEY and raw.pop(m.VERSION_KEY) == 1
        assert type(cls.VERSION) is int
        _check_map(raw, doc[cls.__name__], doc, cls.__name__)


def test_f32_travels_as_little_endian_bin() -> None:
    obs = instance(m.Observation, np.random.default_rng(2))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    assert raw["scan_ranges"] == np.asarray(obs.scan_ranges, dtype="<f4").tobytes()
    back = m.Observation.decode(obs.encode())
    assert back.scan_ranges.dtype == np.dtype("<f4") and not back.scan_ranges.flags.writeable

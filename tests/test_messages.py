"""The wire codec: round trips of every message in ALL_MESSAGES, and every kind of bad payload refused
with a MessageError that names the key and the field path."""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from typing import Any, Literal

import msgpack
import numpy as np
import pytest

from runtime import messages as m
from runtime.messages import ALL_MESSAGES, F32, MessageError

KEY = "hs/r1/robot/0/cmd"


# ------------------------------------------------------------------ a generator of valid instances


def _value(tp: Any, rng: np.random.Generator, depth: int = 0) -> Any:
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
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _instance(tp, rng, depth + 1)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return args[int(rng.integers(0, len(args)))]
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)][0]
        return None if rng.random() < 0.3 else _value(inner, rng, depth)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], rng, depth) for _ in range(3))
        return tuple(_value(a, rng, depth) for a in args)
    if origin is list:
        return [_value(args[0], rng, depth) for _ in range(3)]
    if origin is dict:
        return {_value(args[0], rng, depth): _value(args[1], rng, depth) for _ in range(3)}
    raise TypeError(f"no generator for {tp!r}")


def _instance(cls: type, rng: np.random.Generator, depth: int = 0) -> Any:
    hints = typing.get_type_hints(cls)
    vals = {f.name: _value(hints[f.name], rng, depth) for f in dataclasses.fields(cls)}
    if "z_range" in vals:  # [low, high]
        vals["z_range"] = tuple(sorted(vals["z_range"]))
    if cls is m.Measurement:
        vals["id"] = (vals["robot"], vals["id"][1])
    if cls is m.Coverage:  # rows of run lengths that add up to nx, one per row of the grid
        vals.update(nx=3, ny=3, rows=[[1, 2], [0, 3], [3]])
    if "scan_angles" in vals:
        vals["scan_ranges"] = rng.uniform(0, 10, size=len(vals["scan_angles"])).astype("<f4")
    obj = cls(**vals)
    check = getattr(obj, "check", None)
    assert check is None or check() is None, f"generator made an invalid {cls.__name__}: {check()}"
    return obj


def _same(a: Any, b: Any) -> bool:
    """Structural equality that treats lists and tuples alike and compares float32 arrays by value."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a, dtype="<f4"), np.asarray(b, dtype="<f4"))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_round_trip_every_message(cls: type[m.Message]) -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        msg = _instance(cls, rng)
        payload = msg.encode()
        back = cls.decode(payload, KEY)
        assert _same(msg, back), (msg, back)
        assert back.encode() == payload  # decoding then encoding is the identity on the wire
        raw = msgpack.unpackb(payload, strict_map_key=False)
        assert raw[m.VERSION_KEY] == cls.VERSION
        assert set(raw) == {f.name for f in dataclasses.fields(cls)} | {m.VERSION_KEY}


def test_f32_travels_as_little_endian_bin() -> None:
    obs = _instance(m.Observation, np.random.default_rng(2))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    assert isinstance(raw["scan_ranges"], bytes)
    assert raw["scan_ranges"] == np.asarray(obs.scan_ranges, dtype="<f4").tobytes()


def test_decoded_messages_are_immutable() -> None:
    cmd = m.Command.decode(m.Command(1, 0, 2, 0.5, 0.1).encode(), KEY)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.v = 3.0  # type: ignore[misc]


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
    assert err.key == KEY and str(err).startswith(KEY + ": ")
    return err


def test_random_bytes_refused() -> None:
    rng = np.random.default_rng(5)
    for n in (0, 1, 7, 64, 500):
        for _ in range(20):
            _refused(rng.bytes(n))


def test_truncated_msgpack_refused() -> None:
    payload = m.Command(1, 0, 2, 0.5, 0.1).encode()
    for cut in range(len(payload)):
        _refused(payload[:cut])
    err = _refused(payload + b"\x00")  # trailing bytes
    assert "not msgpack" in err.reason


def test_not_a_map_refused() -> None:
    assert "expected a map" in _refused(msgpack.packb([1, 2, 3])).reason


@pytest.mark.parametrize(("field", "value", "path"), [
    ("v", "fast", ".v"), ("k", 1.5, ".k"), ("k", True, ".k"), ("robot", None, ".robot"),
    ("w", [1.0], ".w"), ("incarnation", 2**63, ".incarnation"),
])
def test_wrong_types_refused_with_field_path(field: str, value: Any, path: str) -> None:
    err = _refused(msgpack.packb(_cmd_map(**{field: value})))
    assert err.path == path, err


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_refused(bad: float) -> None:
    err = _refused(msgpack.packb(_cmd_map(v=bad)))
    assert err.path == ".v" and "finite" in err.reason


def test_non_finite_in_nested_and_f32_fields_refused() -> None:
    obs = _instance(m.Observation, np.random.default_rng(3))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    ranges = np.frombuffer(raw["scan_ranges"], dtype="<f4").copy()
    ranges[2] = np.nan
    err = _refused(msgpack.packb({**raw, "scan_ranges": ranges.tobytes()}), m.Observation)
    assert err.path == ".scan_ranges"
    raw2 = msgpack.unpackb(obs.encode(), strict_map_key=False)
    raw2["neighbors"][1]["pose"][2] = math.inf
    err = _refused(msgpack.packb(raw2), m.Observation)
    assert err.path == ".neighbors[1].pose[2]"


def test_oversized_arrays_refused() -> None:
    obs = _instance(m.Observation, np.random.default_rng(4))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    huge = np.zeros(m.MAX_LIST + 1, dtype="<f4").tobytes()
    err = _refused(msgpack.packb({**raw, "scan_angles": huge, "scan_ranges": huge}), m.Observation)
    assert err.path == ".scan_angles" and "longer" in err.reason
    raw["neighbors"] = [{"id": 1, "pose": [0.0, 0.0, 0.0]}] * (m.MAX_LIST + 1)
    err = _refused(msgpack.packb(raw), m.Observation)
    assert err.path == ".neighbors"
    poly = [[0.0, 0.0]] * 65  # polygons hold at most 64 vertices
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    raw["seen_obstacles"][0]["polygon"] = poly
    err = _refused(msgpack.packb(raw), m.Observation)
    assert err.path == ".seen_obstacles[0].polygon"
    # a payload bigger than the message's size limit is refused before parsing
    err = _refused(b"\x00" * (m.Command.MAX_SIZE + 1))
    assert "exceeds" in err.reason


def test_f32_length_mismatch_and_odd_bytes_refused() -> None:
    obs = _instance(m.Observation, np.random.default_rng(6))
    raw = msgpack.unpackb(obs.encode(), strict_map_key=False)
    err = _refused(msgpack.packb({**raw, "scan_ranges": raw["scan_ranges"][:-4]}), m.Observation)
    assert "differ in length" in err.reason
    err = _refused(msgpack.packb({**raw, "scan_ranges": raw["scan_ranges"][:-1]}), m.Observation)
    assert err.path == ".scan_ranges" and "multiple of 4" in err.reason


def test_missing_and_unknown_fields_refused() -> None:
    err = _refused(msgpack.packb(_cmd_map(w=_DEL)))
    assert err.path == ".w" and "missing" in err.reason
    err = _refused(msgpack.packb(_cmd_map(colour="red")))
    assert "unknown field" in err.reason and "colour" in err.reason
    rep = _instance(m.Report, np.random.default_rng(7))
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    del raw["measurements"][0]["sensor"]
    err = _refused(msgpack.packb(raw), m.Report)
    assert err.path == ".measurements[0].sensor"


@pytest.mark.parametrize("version", [_DEL, 0, 2, "1", True, None])
def test_wrong_version_refused(version: Any) -> None:
    err = _refused(msgpack.packb(_cmd_map(_v=version)))
    assert err.path == "._v" and "version" in err.reason


def test_enum_and_check_constraints_refused() -> None:
    rep = _instance(m.Report, np.random.default_rng(8))
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    err = _refused(msgpack.packb({**raw, "mode": "dance"}), m.Report)
    assert err.path == ".mode"
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    raw["measurements"][0]["sensor"] = "sonar"
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[0].sensor"
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    raw["measurements"][0]["id"][0] = raw["measurements"][0]["robot"] + 1  # id must be (robot, seq)
    assert _refused(msgpack.packb(raw), m.Report).path == ".measurements[0]"
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    raw["new_targets"][0]["z_range"] = [2.0, 1.0]
    assert _refused(msgpack.packb(raw), m.Report).path == ".new_targets[0]"
    raw = msgpack.unpackb(rep.encode(), strict_map_key=False)
    raw["new_obstacles"][0]["polygon"] = [[0.0, 0.0], [1.0, 1.0]]
    assert _refused(msgpack.packb(raw), m.Report).path == ".new_obstacles[0]"


def test_deep_nesting_refused_without_crash() -> None:
    # {"v": [[[[...1...]]]]}, 100,000 levels deep, written byte by byte
    blob = b"\x81\xa1v" + b"\x91" * 100_000 + b"\x01"
    _refused(blob)


def test_map_keys_must_have_the_declared_type() -> None:
    plan = _instance(m.Plan, np.random.default_rng(9))
    raw = msgpack.unpackb(plan.encode(), strict_map_key=False)
    raw["assignments"] = {"zero": [1, 2]}
    err = _refused(msgpack.packb(raw), m.Plan)
    assert err.path == ".assignments.<key>"


# ------------------------------------------------------------------ the generated fast path


def _all_codecs() -> list[type]:
    seen: list[type] = []

    def walk(cls: type) -> None:
        if cls in seen:
            return
        seen.append(cls)
        for tp in typing.get_type_hints(cls).values():
            stack = [tp]
            while stack:
                t = stack.pop()
                if isinstance(t, type) and dataclasses.is_dataclass(t):
                    walk(t)
                stack.extend(typing.get_args(t))

    for c in ALL_MESSAGES:
        walk(c)
    return seen


@pytest.mark.parametrize("cls", _all_codecs(), ids=lambda c: c.__name__)
def test_generated_codec_agrees_with_reference(cls: type) -> None:
    """The straight-line codec gives the same objects and the same wire maps as the reference one."""
    codec = m._codec_of(cls)
    rng = np.random.default_rng(11)
    for _ in range(5):
        obj = _instance(cls, rng)
        assert msgpack.packb(codec.encode_obj(obj)) == msgpack.packb(codec.encode_checked(obj))
        wire = msgpack.unpackb(msgpack.packb(codec.encode_obj(obj), use_bin_type=True), strict_map_key=False)
        fast = codec.fast_decode(wire, "")
        assert fast is not None  # the common case takes the fast path
        assert _same(fast, codec.decode_checked(wire, ""))


def test_fast_path_defers_on_anything_unusual() -> None:
    """Ints in float fields, tuples sent as maps, extra keys: the reference decoder decides."""
    codec = m._codec_of(m.Command)
    wire = _cmd_map(v=1)  # an int where a float is expected: accepted, converted
    assert codec.fast_decode(wire, "") is None
    assert m.Command.decode(msgpack.packb(wire), KEY).v == 1.0
    assert isinstance(m.Command.decode(msgpack.packb(wire), KEY).v, float)
    assert codec.fast_decode(_cmd_map(extra=1), "") is None
    assert codec.fast_decode(_cmd_map(k=_DEL), "") is None
    assert codec.fast_decode(_cmd_map(w=math.nan), "") is None


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_generated_message_codec_agrees_with_reference_and_takes_the_fast_path(
        cls: type[m.Message], monkeypatch: pytest.MonkeyPatch) -> None:
    """From bytes and to bytes in one generated function: the same objects as the reference path
    (``_decode_message``) and the same bytes as ``msgpack.packb``, without calling the reference
    path for a valid message (given as bytes, bytearray or memoryview)."""
    codec = m._codec_of(cls)
    assert cls.decode is codec.message_decode and cls.encode is codec.message_encode  # installed on the class
    rng = np.random.default_rng(12)
    calls: list[object] = []
    for _ in range(5):
        obj = _instance(cls, rng)
        payload = obj.encode()
        d = codec.encode_checked(obj)
        d["_v"] = cls.VERSION
        assert payload == msgpack.packb(d, use_bin_type=True)
        ref = m._decode_message(cls, payload, KEY)
        monkeypatch.setitem(codec.message_decode.__globals__, "SLOW", lambda *a: calls.append(a))
        for given in (payload, bytearray(payload), memoryview(payload)):
            assert _same(cls.decode(given, KEY), ref)
        monkeypatch.undo()
        assert calls == []


def test_generated_decode_refuses_as_the_reference_and_recovers() -> None:
    """Trailing and truncated bytes, a float version, an oversized payload: the reference path decides
    (and names the problem), and the thread's Unpacker is fresh for the next message."""
    good = m.Command(1, 0, 2, 0.5, 0.1).encode()
    for bad in (good + b"\x00", good + good, good[:-3]):
        err = _refused(bad)
        assert "not msgpack" in err.reason
        assert m.Command.decode(good, KEY) == m.Command(1, 0, 2, 0.5, 0.1)
    assert m.Command.decode(msgpack.packb(_cmd_map(_v=1.0)), KEY).k == 3  # 1.0 == 1: the reference accepts it
    big = m.AgentLog(robot=0, incarnation=1, obstacles=[], targets=[], measurements=[
        m.Measurement(id=(0, i), robot=0, target=i % 7, sensor="wide", z=1, condition=0, k=i, t=0.1 * i)
        for i in range(20_000)])
    payload = big.encode()
    assert len(payload) > m.MAX_BYTES  # decoded by the reference path; the grown packer is not kept
    assert _same(m.AgentLog.decode(payload, KEY), big)
    assert "packer" not in m._TLS.__dict__


def test_codec_is_safe_on_many_threads() -> None:
    """Each thread has its own Packer and Unpacker: messages encoded and decoded on 4 threads at once,
    bad ones among them, come out whole."""
    import threading

    rng = np.random.default_rng(13)
    objs = [_instance(c, rng) for c in ALL_MESSAGES for _ in range(3)]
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


def test_float_and_point_lists_fast_path_agrees_and_defers() -> None:
    """list[float] and list[Point] decode in one loop in the common case; anything else (an int, a
    non-finite float, a 3-vector, a tuple) goes to the checked decoder, with its error path."""
    tgt = m.PlanTarget(id=1, polygon=[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], z_range=(0.0, 1.0),
                       belief=[0.25, 0.75], value=0.5, entropy=0.8, classified=False)
    plan = m.Plan(k=3, version=1, incarnation=1, assignments={0: [1]}, targets=[tgt], obstacles_version=0,
                  robot_modes={0: "exploit"}, classified=0, goal=2)
    back = m.Plan.decode(plan.encode())
    assert back.k == 3 and back.assignments == {0: (1,)}
    assert back.targets[0].polygon == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))
    assert type(back.targets[0].polygon[0]) is tuple and back.targets[0].belief == (0.25, 0.75)
    raw = msgpack.unpackb(plan.encode(), strict_map_key=False)
    for path, bad, why in [(("polygon", 1), [1.0, float("nan")], "finite"), (("polygon", 2), [1.0, 2.0, 3.0], "2"),
                           (("belief", 0), "x", "float")]:
        d = copy.deepcopy(raw)
        d["targets"][0][path[0]][path[1]] = bad
        with pytest.raises(m.MessageError, match=why) as err:
            m.Plan.decode(msgpack.packb(d))
        assert f".targets[0].{path[0]}[{path[1]}]" in str(err.value)
    d = copy.deepcopy(raw)
    d["targets"][0]["belief"][1] = 1  # an int where a float is due: accepted as the checked decoder does
    assert m.Plan.decode(msgpack.packb(d)).targets[0].belief == (0.25, 1.0)


# ---------------------------------------------------------------- messages that change only in k


def _plan(k: int, version: int = 3, beliefs: float = 0.3) -> m.Plan:
    pts = [m.PlanTarget(id=j, polygon=[(0.0, 0.0), (1.0, 0.0), (1.0, float(j + 1))], z_range=(0.0, 1.0),
                      belief=[beliefs, 0.7 - beliefs, 0.3], value=0.5, entropy=1.2, classified=False,
                      condition=None) for j in range(12)]
    return m.Plan(k=k, version=version, incarnation=1, assignments={0: [1, 2], 1: [3]}, targets=pts,
                obstacles_version=2, robot_modes={0: "explore", 1: "exploit"}, classified=2, goal=6)


@pytest.mark.parametrize("k", [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**40])
def test_with_k_is_what_encoding_with_that_k_gives(k: int) -> None:
    from runtime.messages import with_k

    assert with_k(_plan(100).encode(), k) == _plan(k).encode()
    assert with_k(m.Command(k=5, robot=1, incarnation=2, v=0.1, w=0.2).encode(), k) == \
        m.Command(k=k, robot=1, incarnation=2, v=0.1, w=0.2).encode()


def test_same_but_k_reuses_the_last_plan_and_decodes_anything_else() -> None:
    from runtime.messages import SameButK, with_k

    cache = SameButK(m.Plan)
    first = _plan(7).encode()
    assert cache.decode(first, "p") == m.Plan.decode(first) and cache.reused == 0
    for k in (8, 9, 300, 70000):  # the same plan at later ticks: reused, with the new k
        assert cache.decode(with_k(first, k), "p") == m.Plan.decode(with_k(first, k))
    assert cache.reused == 4
    changed = _plan(70001, version=4, beliefs=0.2).encode()  # anything else: decoded in full
    assert cache.decode(changed, "p") == m.Plan.decode(changed) and cache.reused == 4
    with pytest.raises(MessageError) as e:  # the last plan with a k out of range: refused, naming the key
        cache.decode(with_k(changed, 2**63), "hs/r/coord/plan")
    assert "hs/r/coord/plan" in str(e.value) and ".k" in str(e.value)
    with pytest.raises(MessageError):
        cache.decode(b"\x81\xa1k\xc3", "p")  # k = true: not an int, and not the last plan either
    with pytest.raises(TypeError):
        SameButK(m.PlanTarget)  # its first field is not k


# ------------------------------------------------------------------ memo fields (MEMO metadata)

def _obs_with(obstacles: list[Any]) -> dict:
    o = m.Observation(k=3, t=0.3, robot=0, pose=(1.0, 2.0, 0.1), vel=(0.0, 0.0), scan_angles=np.zeros(2, "<f4"),
                      scan_ranges=np.ones(2, "<f4"), seen_obstacles=[], seen_targets=[], measurements=[], neighbors=[])
    d = m._codec_of(m.Observation).encode_checked(o)
    d["_v"] = m.Observation.VERSION
    d["seen_obstacles"] = obstacles
    return d


def test_memo_field_elements_are_decoded_once_and_shared() -> None:
    """An element whose bytes were decoded before (a polygon seen again next tick) is the object
    decoded then; the message equals the reference decoder's either way."""
    a = {"id": 4, "polygon": [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]}
    b = {"id": 5, "polygon": [[2.0, 0.0], [3.0, 0.0], [2.5, 1.5], [2.0, 1.0]]}
    p1 = msgpack.packb(_obs_with([a, b]), use_bin_type=True)
    p2 = msgpack.packb(_obs_with([b]), use_bin_type=True)
    o1 = m.Observation.decode(p1, KEY)
    o2 = m.Observation.decode(p2, KEY)
    assert o2.seen_obstacles[0] is o1.seen_obstacles[1]
    assert _same(o1, m._decode_message(m.Observation, p1, KEY)) and _same(o2, m._decode_message(m.Observation, p2, KEY))
    assert o1.seen_obstacles == (m.ObstacleInfo(4, ((0.0, 0.0), (1.0, 0.0), (0.5, 1.0))),
                                 m.ObstacleInfo(5, ((2.0, 0.0), (3.0, 0.0), (2.5, 1.5), (2.0, 1.0))))


@pytest.mark.parametrize("bad", [
    [{"id": 4, "polygon": [[0.0, 0.0], [1.0, 0.0]]}],  # two vertices
    [{"id": 4, "polygon": [[0.0, 0.0], [1.0, float("nan")], [0.5, 1.0]]}],
    [{"id": 4, "polygon": [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]], "extra": 1}],
    [{"id": 4, "polygon": [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]}] * (m.MAX_LIST + 1),
    {"id": 4},  # not an array
    [7],
])
def test_a_bad_memo_element_is_refused_as_the_reference_refuses_it(bad: Any) -> None:
    """Also after a good element was memoised: the error (and its field path) is the reference's, and
    a good message decodes right after."""
    good = msgpack.packb(_obs_with([{"id": 4, "polygon": [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]}]), use_bin_type=True)
    m.Observation.decode(good, KEY)
    payload = msgpack.packb(_obs_with(bad), use_bin_type=True)
    with pytest.raises(MessageError) as ref:
        m._decode_message(m.Observation, payload, KEY)
    err = _refused(payload, m.Observation)
    assert str(err) == str(ref.value) and ".seen_obstacles" in str(err)
    assert m.Observation.decode(good, KEY).seen_obstacles[0].id == 4


def test_memo_keeps_at_most_its_cap_and_stays_right(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(m, "MEMO_CAP", 8)
    for i in range(40):
        obst = [{"id": i + j, "polygon": [[float(i), 0.0], [1.0, 0.0], [0.5, float(j + 1)]]} for j in range(3)]
        p = msgpack.packb(_obs_with(obst), use_bin_type=True)
        assert _same(m.Observation.decode(p, KEY), m._decode_message(m.Observation, p, KEY))
    memo = m.Observation.decode.__globals__["M7"].__closure__
    sizes = [len(c.cell_contents) for c in memo if isinstance(c.cell_contents, dict)]
    assert sizes and max(sizes) <= 8


def test_memo_field_elements_are_encoded_once_per_object_and_follow_new_objects(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The encoder keeps each element object's map: the bytes are the reference encoder's whether the
    element is met for the first time or again, and another object (even with the same id) is encoded
    from what it holds."""
    monkeypatch.setattr(m, "MEMO_CAP", 8)
    ref_codec = m._codec_of(m.Observation)

    def reference(o: m.Observation) -> bytes:
        d = ref_codec.encode_checked(o)
        d["_v"] = m.Observation.VERSION
        return msgpack.packb(d, use_bin_type=True)

    def obs(obstacles: list[m.ObstacleInfo]) -> m.Observation:
        return m.Observation(k=3, t=0.3, robot=0, pose=(1.0, 2.0, 0.1), vel=(0.0, 0.0),
                             scan_angles=np.zeros(2, "<f4"), scan_ranges=np.ones(2, "<f4"),
                             seen_obstacles=obstacles, seen_targets=[], measurements=[], neighbors=[])

    a = m.ObstacleInfo(4, [(0.0, 0.0), (1.0, 0.0), (0.5, 1.0)])
    b = m.ObstacleInfo(5, [(2.0, 0.0), (3.0, 0.0), (2.5, 1.5)])
    first = obs([a, b]).encode()
    assert first == reference(obs([a, b])) and obs([a, b]).encode() == first
    assert obs([b]).encode() == reference(obs([b]))
    for i in range(40):  # new objects every time (past the cap): each encoded from its own contents
        c = m.ObstacleInfo(i, [(float(i), 0.0), (1.0, 0.0), (0.5, float(i + 1))])
        assert obs([c, a]).encode() == reference(obs([c, a]))
        assert m.Observation.decode(obs([c]).encode(), KEY).seen_obstacles[0].id == i
    memo = m.Observation.encode.__globals__["E7"].__closure__
    sizes = [len(cell.cell_contents) for cell in memo if isinstance(cell.cell_contents, dict)]
    assert sizes and max(sizes) <= 8


def test_a_fixed_tuple_of_the_wrong_length_is_not_encoded() -> None:
    """The written-out encoders of fixed tuples (pose, id) fall back to the reference for any other
    length, which raises, rather than dropping or inventing an element."""
    bad_id = m.Measurement(id=(1, 2, 3), robot=1, target=0, sensor="wide", z=0, condition=0, k=0, t=0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        m._codec_of(m.Measurement).encode_checked(bad_id)
    with pytest.raises(ValueError):
        m._codec_of(m.Measurement).encode_obj(bad_id)
    short_pose = m.Report(k=1, robot=1, incarnation=1, pose=(0.0, 1.0), vel=(0.0, 0.0), mode="explore",  # type: ignore[arg-type]
                        distance=0.0, new_obstacles=[], new_targets=[], measurements=[])
    with pytest.raises(ValueError):
        short_pose.encode()

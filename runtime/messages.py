"""Wire messages: frozen dataclasses, MessagePack maps on the wire, strict validation on decode.

Every message is a msgpack *map* from field name to value, with the extra key ``"_v"`` holding the
schema version (DESIGN §2). Nested messages are maps too; tuples travel as arrays; numeric arrays
(scan ranges) travel as raw little-endian float32 ``bin``. Decoding checks everything msgpack does
not: the version, missing and unknown fields, types, finiteness of floats, lengths of arrays, enum
values. A failure raises :class:`MessageError` naming the key and the field path, e.g.
``hs/r1/robot/0/cmd: .v: expected a finite float, got nan``.

docs/PROTOCOL.md documents the same schema for clients in other languages.

Speed: each class's codec is generated code (``_gen_fast``, ``_gen_message``), built once per
process (``prepare_codecs``): for a message, one function from bytes to object and one back, put on
the class in place of :class:`Message`'s generic ``encode``/``decode``, using this thread's msgpack
Unpacker and Packer. It takes the common case only; anything else goes to the reference decoder
(``_decode_message``, ``_Codec.decode_checked``), which decides and names the problem, so both give
the same objects, bytes and errors (tests/test_messages.py).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import types
import typing
from collections.abc import Callable
from typing import Any, ClassVar, Literal

import msgpack
import numpy as np

SCHEMA_VERSION = 1
VERSION_KEY = "_v"
MAX_LIST = 4096  # longest array accepted in any field unless the field says otherwise
MAX_BYTES = 1 << 20  # largest message accepted, and largest bin field
MAX_STR = 256


class MessageError(ValueError):
    """A payload that is not a valid message. ``key`` is the Zenoh key, ``path`` the field path."""

    def __init__(self, reason: str, path: str = "", key: str = ""):
        self.reason = reason
        self.path = path
        self.key = key
        super().__init__(self._text())

    def _text(self) -> str:
        where = f"{self.key}: " if self.key else ""
        return f"{where}{self.path or '.'}: {self.reason}"

    def at(self, key: str) -> MessageError:
        self.key = key
        self.args = (self._text(),)
        return self


class F32:
    """Marker type: a 1-D float32 numpy array, carried as raw little-endian bytes."""


Sensor = Literal["wide", "accurate"]
Mode = Literal["explore", "exploit", "avoid", "idle"]
Point = tuple[float, float]
Pose = tuple[float, float, float]


def _fail(reason: str, path: str) -> typing.NoReturn:
    raise MessageError(reason, path)


# ---------------------------------------------------------------- compiled codecs per type

_Decoder = Callable[[Any, str], Any]
_Encoder = Callable[[Any], Any]
_M = typing.TypeVar("_M")


def _dec_float(x: Any, path: str) -> float:
    if type(x) is float and x - x == 0.0:  # fast path: a finite float (x - x is nan for inf and nan)
        return x
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        _fail(f"expected a float, got {type(x).__name__}", path)
    f = float(x)
    if not math.isfinite(f):
        _fail(f"expected a finite float, got {f}", path)
    return f


def _dec_int(x: Any, path: str) -> int:
    if type(x) is int and -(2**62) <= x <= 2**62:  # fast path
        return x
    if isinstance(x, bool) or not isinstance(x, int):
        _fail(f"expected an int, got {type(x).__name__}", path)
    if not -(2**62) <= x <= 2**62:
        _fail("int out of range", path)
    return x


def _dec_str(x: Any, path: str) -> str:
    if not isinstance(x, str):
        _fail(f"expected a string, got {type(x).__name__}", path)
    if len(x) > MAX_STR:
        _fail(f"string longer than {MAX_STR}", path)
    return x


def _dec_bool(x: Any, path: str) -> bool:
    if not isinstance(x, bool):
        _fail(f"expected a bool, got {type(x).__name__}", path)
    return x


_FINITE, _COUNT = np.isfinite, np.count_nonzero


def _dec_f32(x: Any, path: str) -> np.ndarray:
    if not isinstance(x, (bytes, bytearray)):
        _fail(f"expected float32 bytes, got {type(x).__name__}", path)
    if len(x) % 4:
        _fail(f"float32 bytes of length {len(x)} (not a multiple of 4)", path)
    if len(x) > 4 * MAX_LIST:
        _fail(f"array longer than {MAX_LIST}", path)
    a = np.frombuffer(x if type(x) is bytes else bytes(x), dtype="<f4")  # read-only either way
    if _COUNT(_FINITE(a)) != len(a):  # (isfinite(a).all() goes through a Python wrapper: 3.6 µs against 2.1)
        _fail("array holds a non-finite value", path)
    return a


def _enc_f32(a: Any) -> bytes:
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def _ident(x: Any) -> Any:
    return x


def _fast_float_list(elem: Any) -> Callable[[list], tuple | None] | None:
    """For list[float], list[int] and list[tuple[float, ...]] (polygons, beliefs, assignments): a
    decoder of the common case (msgpack lists of finite floats, of ints in range) that returns None on
    anything else, so that the checked decoder runs and names the problem. Its result equals the
    checked decoder's."""
    if elem is int:
        def ints(x: list) -> tuple | None:
            for v in x:
                if type(v) is not int or not -_INT_BOUND <= v <= _INT_BOUND:
                    return None
            return tuple(x)

        return ints
    if elem is float:
        def floats(x: list) -> tuple | None:
            for v in x:
                if type(v) is not float or v - v != 0.0:
                    return None
            return tuple(x)

        return floats
    eargs = typing.get_args(elem)
    if typing.get_origin(elem) is tuple and eargs and all(a is float for a in eargs):
        n = len(eargs)

        def points(x: list) -> tuple | None:
            for v in x:
                if type(v) is not list or len(v) != n:
                    return None
                for f in v:
                    if type(f) is not float or f - f != 0.0:
                        return None
            return tuple(map(tuple, x))

        return points
    return None


def _compile(tp: Any, max_len: int = MAX_LIST) -> tuple[_Decoder, _Encoder]:
    """Build (decoder, encoder) for a field type annotation."""
    if tp is float:
        return _dec_float, float
    if tp is int:
        return _dec_int, int
    if tp is str:
        return _dec_str, str
    if tp is bool:
        return _dec_bool, bool
    if tp is F32:
        return _dec_f32, _enc_f32
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        codec = _codec_of(tp)
        return codec.decode_obj, codec.encode_obj
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Literal:
        allowed = set(args)

        def dec_lit(x: Any, path: str) -> Any:
            if isinstance(x, bool) or x not in allowed:
                _fail(f"expected one of {sorted(map(str, allowed))}, got {x!r}", path)
            return x

        return dec_lit, _ident
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"unsupported union {tp}")
        d, e = _compile(inner[0], max_len)

        def dec_opt(x: Any, path: str) -> Any:
            return None if x is None else d(x, path)

        def enc_opt(x: Any) -> Any:
            return None if x is None else e(x)

        return dec_opt, enc_opt
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return _compile(list[args[0]], max_len)  # type: ignore[valid-type]
        parts = [_compile(a) for a in args]
        n = len(parts)

        def dec_tup(x: Any, path: str) -> tuple:
            if not isinstance(x, (list, tuple)):
                _fail(f"expected an array of {n}, got {type(x).__name__}", path)
            if len(x) != n:
                _fail(f"expected an array of {n}, got {len(x)}", path)
            try:  # element paths are built only to name a problem (see dec_list)
                return tuple([p[0](v, path) for p, v in zip(parts, x, strict=True)])
            except MessageError:
                return tuple(p[0](v, f"{path}[{i}]") for i, (p, v) in enumerate(zip(parts, x, strict=True)))

        def enc_tup(x: Any) -> list:
            return [p[1](v) for p, v in zip(parts, x, strict=True)]

        return dec_tup, enc_tup
    if origin is list:
        d, e = _compile(args[0])
        fast = _fast_float_list(args[0])

        def dec_list(x: Any, path: str) -> tuple:
            if fast is not None and type(x) is list and len(x) <= max_len:
                out = fast(x)  # the common case (floats or points of floats) in one tight loop
                if out is not None:
                    return out
            if not isinstance(x, (list, tuple)):
                _fail(f"expected an array, got {type(x).__name__}", path)
            if len(x) > max_len:
                _fail(f"array longer than {max_len}", path)
            try:
                return tuple([d(v, path) for v in x])
            except MessageError:  # decode again with each element's path: the same first problem, named
                return tuple(d(v, f"{path}[{i}]") for i, v in enumerate(x))

        def enc_list(x: Any) -> list:
            return [e(v) for v in x]

        eargs = typing.get_args(args[0])
        if typing.get_origin(args[0]) is tuple and len(eargs) == 2 and all(a is float for a in eargs):
            def enc_points(x: Any) -> list:  # polygons: what enc_list gives (msgpack packs tuples as arrays)
                return [(float(a), float(b)) for a, b in x]

            return dec_list, enc_points
        return dec_list, enc_list
    if origin is dict:
        dk, ek = _compile(args[0])
        dv, ev = _compile(args[1])

        def dec_dict(x: Any, path: str) -> dict:
            if not isinstance(x, dict):
                _fail(f"expected a map, got {type(x).__name__}", path)
            if len(x) > max_len:
                _fail(f"map larger than {max_len}", path)
            try:  # paths are built only to name a problem (see dec_list)
                return {dk(k, path): dv(v, path) for k, v in x.items()}
            except MessageError:
                return {dk(k, f"{path}.<key>"): dv(v, f"{path}[{k!r}]") for k, v in x.items()}

        def enc_dict(x: Any) -> dict:
            return {ek(k): ev(v) for k, v in x.items()}

        return dec_dict, enc_dict
    raise TypeError(f"unsupported field type {tp!r}")


class _Codec:
    def __init__(self, cls: type):
        hints = typing.get_type_hints(cls)
        self.cls = cls
        self.fields: list[tuple[str, _Decoder, _Encoder]] = []
        for f in dataclasses.fields(cls):
            max_len = f.metadata.get("max", MAX_LIST)
            d, e = _compile(hints[f.name], max_len)
            self.fields.append((f.name, d, e))
        self.names = {name for name, _, _ in self.fields}
        self.top = [(name, d, "." + name) for name, d, _ in self.fields]  # field paths at the top level
        self.check: Callable[[Any], str | None] | None = getattr(cls, "check", None)
        self.fast_decode, self.fast_encode, self.decode_obj = _gen_fast(cls, hints, self.fields, self.decode_checked)
        if issubclass(cls, Message):
            self.message_decode, self.message_encode = _gen_message(cls, hints, self.fields)

    def decode_checked(self, x: Any, path: str) -> Any:
        """The reference decoder: checks field by field, in order, and names the first problem."""
        if not isinstance(x, dict):
            _fail(f"expected a map ({self.cls.__name__}), got {type(x).__name__}", path)
        values = {}
        for name, d, sub in self.top:
            if name not in x:
                _fail("missing field", path + sub)
            values[name] = d(x[name], path + sub)
        # every field is present: more keys than fields (plus "_v" if there) means unknown ones
        if len(x) > len(self.top) + (VERSION_KEY in x):
            extra = set(x) - self.names - {VERSION_KEY}
            _fail(f"unknown field(s) {sorted(map(str, extra))}", path)
        obj = self.cls(**values)
        if self.check is not None:
            problem = obj.check()
            if problem:
                _fail(problem, path)
        return obj

    def encode_obj(self, obj: Any) -> dict:
        return self.fast_encode(obj)

    def encode_checked(self, obj: Any) -> dict:
        """The reference encoder (the generated one must agree with it)."""
        return {name: e(getattr(obj, name)) for name, _, e in self.fields}


_INT_BOUND = 2**62


def _gen_fast(cls: type, hints: dict[str, Any], fields: list[tuple[str, _Decoder, _Encoder]],
              checked: _Decoder) -> tuple[Callable[[Any, str], Any], _Encoder, _Decoder]:
    """Straight-line decoder and encoder for ``cls`` (generated code, as dataclasses does for __init__).

    The decoder accepts only the common case (every field present and of exactly the wire type, no
    unknown field) with the same checks as the reference decoder; anything else returns None and the
    reference decoder :meth:`_Codec.decode_checked` runs, so errors and their paths are the same.
    Fields of composite types use their compiled decoders (which raise with the right path). Fields
    are checked in declaration order, as the reference does, so the first problem reported is the same.
    For a :class:`Message`, :func:`_gen_message` wraps the same lines with the msgpack step.

    The third function is ``decode_obj(x, path)``: the same lines, with ``checked`` (the reference
    decoder) called in place of returning None, and for any exception but a MessageError (whose
    path is right); what a field of this type decodes with.
    """
    ns, body, enc_items = _fast_lines(cls, hints, fields, "return None")
    dec = ["def fast_decode(x, path):", "    if type(x) is not dict: return None", *body, "    return obj"]
    enc = ["def fast_encode(o):", "    return {" + ", ".join(enc_items) + "}"]
    exec("\n".join(dec), ns)  # generated from the class's own field types
    exec("\n".join(enc), ns)
    ns2, body2, _ = _fast_lines(cls, hints, fields, "return CHECKED(x, path)")
    ns2.update(CHECKED=checked, MessageError=MessageError)
    obj = ["def decode_obj(x, path):",
           "    if type(x) is not dict: return CHECKED(x, path)",
           "    try:", *["    " + line for line in body2],
           "    except MessageError:", "        raise",
           "    except Exception:", "        return CHECKED(x, path)",  # anything odd: the reference says what
           "    return obj"]
    exec("\n".join(obj), ns2)
    return ns["fast_decode"], ns["fast_encode"], ns2["decode_obj"]


_NOT_A = {"float": "type({x}) is not float or {x} - {x} != 0.0",  # what the float and int lines test
          "int": "type({x}) is not int or not -B <= {x} <= B"}


def _inline_tuple(name: str, i: int, k: int, conv: str) -> str:
    """The encoder expression of a fixed tuple of ``k`` floats or ints: the list written out, and the
    reference encoder ``E{i}`` (which raises) for a value of another length."""
    items = ", ".join(f"{conv}(o.{name}[{j}])" for j in range(k))
    return f"([{items}] if len(o.{name}) == {k} else E{i}(o.{name}))"


def _fast_lines(cls: type, hints: dict[str, Any], fields: list[tuple[str, _Decoder, _Encoder]],
                fail: str) -> tuple[dict[str, Any], list[str], list[str]]:
    """(namespace, decoder lines from a dict ``x`` to ``obj``, encoder map items) for ``cls``; ``fail``
    is the statement a decoder line runs when the input is not the common case."""
    ns: dict[str, Any] = {"CLS": cls, "B": _INT_BOUND, "_fail": _fail, "CHECK": getattr(cls, "check", None),
                          "_enc_f32": _enc_f32}
    n = len(fields)
    dec = ["    n = len(x)",
           f"    if n != {n} and (n != {n + 1} or {VERSION_KEY!r} not in x): {fail}",
           "    try:"]
    dec += [f"        f{i} = x[{name!r}]" for i, (name, _, _) in enumerate(fields)]
    dec += ["    except KeyError:", f"        {fail}"]
    enc_items = []
    for i, (name, d, e) in enumerate(fields):
        tp = hints[name]
        v = f"f{i}"
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if tp is int:
            dec.append(f"    if type({v}) is not int or not -B <= {v} <= B: {fail}")
            enc_items.append(f"{name!r}: int(o.{name})")
        elif tp is float:
            dec.append(f"    if type({v}) is not float or {v} - {v} != 0.0: {fail}")
            enc_items.append(f"{name!r}: float(o.{name})")
        elif tp is bool:
            dec.append(f"    if type({v}) is not bool: {fail}")
            enc_items.append(f"{name!r}: bool(o.{name})")
        elif tp is str:
            dec.append(f"    if type({v}) is not str or len({v}) > {MAX_STR}: {fail}")
            enc_items.append(f"{name!r}: str(o.{name})")
        elif origin is Literal and all(type(a) is str for a in args):
            ns[f"A{i}"] = frozenset(args)
            dec.append(f"    if type({v}) is not str or {v} not in A{i}: {fail}")
            enc_items.append(f"{name!r}: o.{name}")
        elif origin is tuple and args and (all(a is float for a in args) or all(a is int for a in args)):
            k, conv = len(args), args[0].__name__  # a pose, a velocity, Measurement.id
            bad = _NOT_A[conv]
            conds = " or ".join(bad.format(x=f"{v}[{j}]") for j in range(k))
            dec.append(f"    if type({v}) is not list or len({v}) != {k} or {conds}: {fail}")
            dec.append(f"    {v} = ({', '.join(f'{v}[{j}]' for j in range(k))},)")
            ns[f"E{i}"] = e
            enc_items.append(f"{name!r}: {_inline_tuple(name, i, k, conv)}")
        elif tp is F32:
            ns[f"D{i}"] = d
            dec.append(f"    {v} = D{i}({v}, path + {'.' + name!r})")
            enc_items.append(f"{name!r}: _enc_f32(o.{name})")
        else:
            ns[f"D{i}"], ns[f"E{i}"] = d, e
            dec.append(f"    {v} = D{i}({v}, path + {'.' + name!r})")
            enc_items.append(f"{name!r}: E{i}(o.{name})")
    if hasattr(cls, "__post_init__") or not all(isinstance(cls.__dict__.get(name), types.MemberDescriptorType)
                                                    for name, _, _ in fields):
        dec.append(f"    obj = CLS({', '.join(f'f{i}' for i in range(n))})")
    else:  # a slots dataclass: the slots set directly, what its __init__ does (3× faster, 2.5× when cold)
        ns["NEW"] = object.__new__
        dec.append("    obj = NEW(CLS)")
        for i, (name, _, _) in enumerate(fields):
            ns[f"S{i}"] = cls.__dict__[name].__set__
            dec.append(f"    S{i}(obj, f{i})")
    dec += ["    if CHECK is not None:", "        problem = obj.check()", "        if problem:",
            "            _fail(problem, path)"]
    return ns, dec, enc_items


class _RawItems(list):
    """A memo field's elements as raw msgpack bytes (the generated decoder's intermediate form)."""

    __slots__ = ()


_TLS = threading.local()  # this thread's msgpack Packer and Unpacker (see _gen_message)
_KEEP_PACKER = 1 << 20  # a thread's packer that grew past this (an AgentLog) is dropped, not kept


def _new_packer() -> msgpack.Packer:
    p = _TLS.packer = msgpack.Packer(use_bin_type=True)
    return p


def _new_unpacker() -> msgpack.Unpacker:
    u = _TLS.unpacker = msgpack.Unpacker(strict_map_key=False, max_buffer_size=MAX_BYTES)
    return u


def _drop(name: str) -> None:
    _TLS.__dict__.pop(name, None)


MEMO = {"memo": True}  # field metadata: decode this list's elements once per distinct encoding (below)
MEMO_CAP = 4096  # distinct encodings kept per memo field (then it starts afresh)


def _memo_decoder(elem: Any, max_len: int) -> Callable[[list], tuple]:
    """For a ``list[Dataclass]`` field marked :data:`MEMO`: the decoder of the list given as the raw
    msgpack bytes of each element. An element whose bytes were seen before gives the object decoded
    then (frozen dataclasses of tuples: safe to share); others are decoded with the element's own
    decoder and kept. Anything wrong raises, and the caller falls back to the reference decoder,
    which names the problem."""
    memo: dict[bytes, Any] = {}
    dec = _codec_of(elem).decode_obj
    unpackb = msgpack.unpackb

    def decode(items: list) -> tuple:
        if len(items) > max_len:
            raise ValueError("too long")
        out = []
        for b in items:
            e = memo.get(b)
            if e is None:
                e = dec(unpackb(b, raw=False, strict_map_key=False, use_list=True), "")
                if len(memo) >= MEMO_CAP:
                    memo.clear()
                memo[b] = e
            out.append(e)
        return tuple(out)

    return decode


def _memo_encoder(elem: Any) -> Callable[[Any], list]:
    """For a ``list[Dataclass]`` field marked :data:`MEMO`: the list's encoder, which encodes an
    element object once and gives the same map again when that very object comes back (the world
    sends its obstacles' and targets' objects in every observation that sees them, the coordinator
    the same PlanTarget as long as nothing about the target changed). Keyed by identity, holding
    the object (so that its id cannot be taken by another while kept): message objects are frozen,
    and their lists must not be changed in place once built, which nothing in hysense does. Keeps
    at most MEMO_CAP objects per field (then starts afresh)."""
    memo: dict[int, tuple[Any, dict]] = {}
    enc = _codec_of(elem).fast_encode

    def encode(items: Any) -> list:
        out = []
        for e in items:
            hit = memo.get(id(e))
            if hit is None or hit[0] is not e:
                if len(memo) >= MEMO_CAP:
                    memo.clear()
                hit = memo[id(e)] = (e, enc(e))
            out.append(hit[1])
        return out

    return encode


def _gen_message(cls: type, hints: dict[str, Any],
                 fields: list[tuple[str, _Decoder, _Encoder]]) -> tuple[Callable[..., Any], Callable[[Any], bytes]]:
    """``(decode(payload, key=""), encode(obj))`` for the message class ``cls``, from bytes to object
    in one generated function each (a message's arrival finds the caches cold, and every call
    counts: this halves the cost of a Command's decode and encode then).

    The decoder takes the common case only (a payload of at most MAX_BYTES, every field as the fast
    decoder wants it, the schema version an int equal to ours); anything else, and every error, goes
    to :func:`_decode_message`, which decides and names the problem, so that the results and the
    errors are those of the reference path. Both use this thread's msgpack Unpacker and Packer
    rather than ``unpackb``/``packb``, which build one per call (a Packer with a 256 kB buffer).
    The Unpacker's limits (each MAX_BYTES) accept everything valid and are no looser than the
    reference's; it must have consumed the whole payload (trailing bytes are an error), and it is
    dropped after anything unusual. A packer that grew past 1 MB is dropped after use."""
    fail_slow = "return SLOW(CLS, payload, key)"
    ns, body, enc_items = _fast_lines(cls, hints, fields, fail_slow)
    ns.update(SLOW=_decode_message, TLS=_TLS, NEWU=_new_unpacker, NEWP=_new_packer, DROP=_drop,
              LIMIT=min(MAX_BYTES, cls.MAX_SIZE), KEEP=_KEEP_PACKER)
    version = cls.VERSION
    memo_fields = {f.name: (typing.get_args(hints[f.name])[0], f.metadata.get("max", MAX_LIST))
                   for f in dataclasses.fields(cls) if f.metadata.get("memo")}  # name -> (element type, max)
    memo = {name: _memo_decoder(elem, max_len) for name, (elem, max_len) in memo_fields.items()}
    if memo:
        # the memo fields' elements stay raw bytes (each element's span, found by skipping it), and
        # their field line decodes them through the memo instead of the list decoder
        ns["MEMO"] = memo
        for i, (name, _, _) in enumerate(fields):
            if name in memo:
                line = f"    f{i} = D{i}(f{i}, path + {'.' + name!r})"
                assert line in body, line
                ns[f"M{i}"] = memo[name]
                at = body.index(line)
                body[at:at + 1] = [f"    if type(f{i}) is not RAW: {fail_slow}", f"    f{i} = M{i}(f{i})"]
                ns[f"E{i}"] = _memo_encoder(memo_fields[name][0])
        ns["RAW"] = _RawItems
        unpack = ["        x = {}",
                  "        for _ in range(u.read_map_header()):",
                  "            name = u.unpack()",
                  "            if type(name) is str and name in MEMO:",
                  "                items = RAW()",
                  "                for _ in range(u.read_array_header()):",
                  "                    p0 = u.tell()",
                  "                    u.skip()",
                  "                    items.append(raw[p0 - start:u.tell() - start])",
                  "                x[name] = items",
                  "            else:",
                  "                x[name] = u.unpack()"]
    else:
        unpack = ["        x = u.unpack()"]
    dec = ["def decode(payload, key=''):",
           "    raw = payload if type(payload) is bytes else bytes(payload)",
           "    if len(raw) > LIMIT: return SLOW(CLS, payload, key)",
           "    try:",
           "        u = TLS.unpacker",
           "    except AttributeError:",
           "        u = NEWU()",
           "    try:",
           "        start = u.tell()",
           "        u.feed(raw)",
           *unpack,
           "        if u.tell() - start != len(raw): raise ValueError('trailing bytes')",
           "    except Exception:",
           "        DROP('unpacker')",
           "        return SLOW(CLS, payload, key)",
           "    except BaseException:",
           "        DROP('unpacker')",
           "        raise",
           "    if type(x) is not dict: return SLOW(CLS, payload, key)",
           f"    v = x.get({VERSION_KEY!r})",
           f"    if type(v) is not int or v != {version}: return SLOW(CLS, payload, key)",
           "    path = ''",
           "    try:",
           *["    " + line for line in body],
           "    except Exception:",
           "        return SLOW(CLS, payload, key)",
           "    return obj"]
    enc = ["def encode(o):",
           "    d = {" + ", ".join([*enc_items, f"{VERSION_KEY!r}: {version}"]) + "}",
           "    try:",
           "        p = TLS.packer",
           "    except AttributeError:",
           "        p = NEWP()",
           "    out = p.pack(d)",
           "    if len(out) > KEEP: DROP('packer')",
           "    return out"]
    exec("\n".join(dec), ns)  # generated from the class's own field types
    exec("\n".join(enc), ns)
    return ns["decode"], ns["encode"]


_CODECS: dict[type, _Codec] = {}


def _codec_of(cls: type) -> _Codec:
    """The codec of ``cls``, built on first use. For a message class, building it also puts the
    generated ``encode`` and ``decode`` on the class itself, in place of :class:`Message`'s generic
    ones (which build the codec and hand over): a message is then encoded or decoded in one call."""
    c = _CODECS.get(cls)
    if c is None:
        c = _CODECS[cls] = _Codec(cls)
        if issubclass(cls, Message) and "encode" not in cls.__dict__:
            cls.encode = c.message_encode  # type: ignore[method-assign]
            cls.decode = staticmethod(c.message_decode)  # type: ignore[method-assign,assignment]
    return c


def decoder_of(cls: type[_M]) -> Callable[[bytes, str], _M]:
    """``cls.decode`` once the codec of ``cls`` is built (the generated function, not the generic one)."""
    _codec_of(cls)
    return cls.decode  # type: ignore[attr-defined,no-any-return]


def prepare_codecs() -> int:
    """Build the codec of every message class now (a few ms of generated code in all); how many.

    A node calls it before it declares itself live, so that the first tick does not pay for it
    (the first Command and Report cost an agent 4 ms at k = 0)."""
    todo = list(Message.__subclasses__())
    n = 0
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        # (dataclass(slots=True) leaves the class it replaced among the subclasses: skip that one)
        if dataclasses.is_dataclass(cls) and getattr(sys.modules.get(cls.__module__), cls.__qualname__, None) is cls:
            _codec_of(cls)
            n += 1
    return n


class Message:
    """Base of every top-level message. Subclasses are frozen dataclasses."""

    VERSION: ClassVar[int] = SCHEMA_VERSION
    MAX_SIZE: ClassVar[int] = MAX_BYTES  # largest payload accepted for this message

    def encode(self) -> bytes:
        return _codec_of(type(self)).message_encode(self)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview, key: str = "") -> typing.Self:
        """Decode and validate; raises MessageError naming ``key`` and the field path."""
        return _codec_of(cls).message_decode(payload, key)


def _decode_message(cls: type[_M], payload: bytes | bytearray | memoryview, key: str) -> _M:
    """The reference path from bytes to a message: every check, and the first problem named."""
    try:
        raw = payload if type(payload) is bytes else bytes(payload)
        if len(raw) > cls.MAX_SIZE:  # type: ignore[attr-defined]
            raise MessageError(f"message of {len(raw)} bytes exceeds {cls.MAX_SIZE}")  # type: ignore[attr-defined]
        try:
            x = msgpack.unpackb(raw, raw=False, strict_map_key=False, use_list=True,
                                max_bin_len=MAX_BYTES, max_str_len=MAX_BYTES,
                                max_array_len=cls.MAX_SIZE, max_map_len=cls.MAX_SIZE)  # type: ignore[attr-defined]
        except Exception as exc:  # msgpack raises ValueError subclasses, TypeError, etc.
            raise MessageError(f"not msgpack: {type(exc).__name__}: {exc}") from None
        if not isinstance(x, dict):
            raise MessageError(f"expected a map, got {type(x).__name__}")
        v = x.get(VERSION_KEY)
        if v != cls.VERSION or isinstance(v, bool):  # type: ignore[attr-defined]
            raise MessageError(f"schema version {v!r}, expected {cls.VERSION}", "." + VERSION_KEY)  # type: ignore[attr-defined]
        return _codec_of(cls).decode_obj(x, "")
    except MessageError as err:
        raise err.at(key) from None
    except RecursionError:
        raise MessageError("nesting too deep").at(key) from None


# ---------------------------------------------------------------- per-tick messages that rarely change

_INT_LEN = {0xcc: 2, 0xcd: 3, 0xce: 5, 0xcf: 9, 0xd0: 2, 0xd1: 3, 0xd2: 5, 0xd3: 9}


def k_span(payload: bytes) -> tuple[int, int] | None:
    """Where the value of ``k`` lies in ``payload`` when ``k`` is the message's first field (as
    :meth:`Message.encode` writes it: a map whose first key is ``"k"``, an int value), else None."""
    if len(payload) < 4:
        return None
    b0 = payload[0]
    i = 1 if 0x80 <= b0 <= 0x8F else 3 if b0 == 0xDE else 5 if b0 == 0xDF else 0
    if not i or payload[i:i + 2] != b"\xa1k" or len(payload) <= i + 2:
        return None
    i += 2
    c = payload[i]
    n = 1 if c <= 0x7F or c >= 0xE0 else _INT_LEN.get(c, 0)
    if not n or len(payload) < i + n:
        return None
    return i, i + n


def with_k(payload: bytes, k: int) -> bytes:
    """``payload`` (a message whose first field is ``k``) with ``k`` replaced: byte for byte what
    encoding the same message with that ``k`` gives (msgpack writes an int in its shortest form)."""
    span = k_span(payload)
    if span is None:
        raise ValueError("not a message whose first field is k")
    return payload[:span[0]] + msgpack.packb(int(k)) + payload[span[1]:]


class SameButK(typing.Generic[_M]):
    """Decodes ``cls`` payloads like ``cls.decode``, but a payload that differs from the last one only
    in ``k`` gives the last message with the new ``k`` (validated like any ``k``) without decoding
    the rest again: a plan, about 3 kB that change a few times per run, arrives every tick (its full
    decode costs about 70 µs). Safe on several threads (the last payload is kept as one tuple)."""

    def __init__(self, cls: type[_M]):
        self.cls = cls
        codec = _codec_of(cls)
        if not codec.fields or codec.fields[0][0] != "k":
            raise TypeError(f"{cls.__name__}: the first field is not k")
        self._dec_k = codec.fields[0][1]
        self._check = codec.check
        self._last: tuple[bytes, bytes, _M] | None = None
        self.reused = 0

    def decode(self, payload: bytes | bytearray | memoryview, key: str = "") -> _M:
        raw = payload if type(payload) is bytes else bytes(payload)
        span = k_span(raw)
        last = self._last
        if span is not None and last is not None and raw[span[1]:] == last[1] and raw[:span[0]] == last[0]:
            try:
                k = self._dec_k(msgpack.unpackb(raw[span[0]:span[1]]), ".k")
                msg = dataclasses.replace(last[2], k=k)  # type: ignore[type-var]
                problem = self._check(msg) if self._check is not None else None
                if problem:
                    _fail(problem, "")
            except MessageError as err:
                raise err.at(key) from None
            self.reused += 1
            return msg
        msg = self.cls.decode(raw, key)  # type: ignore[attr-defined]
        if span is not None:
            self._last = (raw[:span[0]], raw[span[1]:], msg)
        return msg


# ---------------------------------------------------------------- the messages (DESIGN §2)


@dataclasses.dataclass(frozen=True, slots=True)
class Tick(Message):
    """``world/tick``: tick k covers sim time [t, t + dt)."""

    k: int
    t: float
    robots_live: list[int]
    mode: Literal["lockstep", "realtime"] = "lockstep"


@dataclasses.dataclass(frozen=True, slots=True)
class ObstacleInfo:
    id: int
    polygon: list[Point] = dataclasses.field(metadata={"max": 64})

    def check(self) -> str | None:
        return None if len(self.polygon) >= 3 else "polygon needs at least 3 vertices"


@dataclasses.dataclass(frozen=True, slots=True)
class TargetInfo:
    id: int
    polygon: list[Point] = dataclasses.field(metadata={"max": 64})
    z_range: tuple[float, float]

    def check(self) -> str | None:
        if len(self.polygon) < 3:
            return "polygon needs at least 3 vertices"
        if self.z_range[0] > self.z_range[1]:
            return "z_range must be [low, high]"
        return None


@dataclasses.dataclass(frozen=True, slots=True)
class Neighbor:
    id: int
    pose: Pose


@dataclasses.dataclass(frozen=True, slots=True)
class Measurement:
    """One class measurement z of one target, by one robot's sensor, under condition λ (1).

    ``id`` = (robot, seq) is assigned by the world and unique for the whole run.
    """

    id: tuple[int, int]
    robot: int
    target: int
    sensor: Sensor
    z: int
    condition: int
    k: int
    t: float

    def check(self) -> str | None:
        if self.z < 0 or self.condition < 0:
            return "z and condition are class/condition indices (>= 0)"
        if self.id[0] != self.robot:
            return "id[0] must equal robot"
        return None


@dataclasses.dataclass(frozen=True, slots=True)
class Observation(Message):
    """``robot/{id}/obs``: what robot ``robot`` senses at tick k (world → agent)."""

    k: int
    t: float
    robot: int
    pose: Pose
    vel: tuple[float, float]
    scan_angles: F32  # rad, robot frame, over the wide FOV
    scan_ranges: F32  # m, clipped to the range sensor's reach ("no reflex" = range)
    seen_obstacles: list[ObstacleInfo] = dataclasses.field(metadata=MEMO)
    seen_targets: list[TargetInfo] = dataclasses.field(metadata=MEMO)
    measurements: list[Measurement]
    neighbors: list[Neighbor]

    def check(self) -> str | None:
        if len(self.scan_angles) != len(self.scan_ranges):
            return (f"scan_angles ({len(self.scan_angles)}) and scan_ranges "
                    f"({len(self.scan_ranges)}) differ in length")
        return None


@dataclasses.dataclass(frozen=True, slots=True)
class Command(Message):
    """``robot/{id}/cmd``: velocity reference for the low-level controller (agent → world)."""

    k: int
    robot: int
    incarnation: int
    v: float  # m/s
    w: float  # rad/s


@dataclasses.dataclass(frozen=True, slots=True)
class Report(Message):
    """``robot/{id}/report``: what agent ``robot`` learnt at tick k (agent → coordinator)."""

    k: int
    robot: int
    incarnation: int
    pose: Pose
    vel: tuple[float, float]
    mode: Mode
    distance: float  # m travelled, by the agent's own odometry
    new_obstacles: list[ObstacleInfo]
    new_targets: list[TargetInfo]
    measurements: list[Measurement]
    goal: tuple[float, float] | None = None  # the milestone being approached, for the viewer


@dataclasses.dataclass(frozen=True, slots=True)
class PlanTarget:
    id: int
    polygon: list[Point] = dataclasses.field(metadata={"max": 64})
    z_range: tuple[float, float]
    belief: list[float]
    value: float  # V_j, bits
    entropy: float  # H(X_j), bits
    classified: bool
    condition: int | None = None  # λ_j once observed


@dataclasses.dataclass(frozen=True, slots=True)
class Plan(Message):
    """``coord/plan``: assignments and target beliefs (coordinator → agents, world)."""

    k: int
    version: int
    incarnation: int
    assignments: dict[int, list[int]]
    targets: list[PlanTarget] = dataclasses.field(metadata=MEMO)
    obstacles_version: int
    robot_modes: dict[int, str]
    classified: int
    goal: int
    coverage_version: int = 0  # the Coverage (coord/coverage) this plan was made with


@dataclasses.dataclass(frozen=True, slots=True)
class KnownMap(Message):
    """``coord/map``: every obstacle known to the team (prior and detected), latched."""

    version: int
    obstacles: list[ObstacleInfo]


@dataclasses.dataclass(frozen=True, slots=True)
class Done(Message):
    """``coord/done``: the mission is over."""

    k: int
    t: float
    reason: Literal["goal", "time_limit", "shutdown"]
    classified: int
    measured: int = 0  # targets with at least one accurate measurement fused (the paper's stopping count)


@dataclasses.dataclass(frozen=True, slots=True)
class Status(Message):
    """``coord/status``: live metrics for the launcher's progress line."""

    k: int
    t: float
    classified: int
    goal: int
    distance: float
    measurements_wide: int
    measurements_accurate: int
    detected: int
    measured: int = 0  # targets with at least one accurate measurement fused


@dataclasses.dataclass(frozen=True, slots=True)
class Control(Message):
    """``control``: launcher → all."""

    cmd: Literal["shutdown"]
    reason: str = ""


@dataclasses.dataclass(frozen=True, slots=True)
class AgentLog(Message):
    """Reply of the ``robot/{id}/log`` queryable: everything agent ``robot`` ever reported."""

    MAX_SIZE: ClassVar[int] = 64 << 20

    robot: int
    incarnation: int
    measurements: list[Measurement] = dataclasses.field(metadata={"max": 200_000})
    obstacles: list[ObstacleInfo] = dataclasses.field(metadata={"max": 4096})
    targets: list[TargetInfo] = dataclasses.field(metadata={"max": 4096})
    # (k, x, y, θ) of every tick it acted on: the coverage grid is rebuilt from them (issue 17)
    poses: list[tuple[int, float, float, float]] = dataclasses.field(default_factory=list,
                                                                     metadata={"max": 1_000_000})


@dataclasses.dataclass(frozen=True, slots=True)
class RobotTruth:
    id: int
    distance: float
    collisions: dict[str, int]


@dataclasses.dataclass(frozen=True, slots=True)
class Truth(Message):
    """Reply of ``world/truth`` (end of run only)."""

    k: int
    t: float
    classes: dict[int, int]  # target id -> true class index
    conditions: dict[int, int]  # target id -> λ index
    robots: list[RobotTruth]
    collisions: dict[str, int]  # pair type -> count
    trajectory_hash: str
    measurements_wide: int
    measurements_accurate: int
    ignored_commands: int  # commands refused for a stale incarnation
    watchdog_stops: int  # robot-ticks on which the command watchdog stopped a robot (its command was stale)
    held_ticks: int = 0  # lockstep ticks stepped on held commands after the step timeout (not the seed's run)


@dataclasses.dataclass(frozen=True, slots=True)
class CoordState(Message):
    """Reply of ``coord/state``: what the coordinator has fused, for the end-of-run audit.

    ``fused`` lists every measurement id fused into the beliefs; ``refusion_error`` is the largest
    absolute difference between the incremental beliefs and a from-scratch fusion of those same
    measurements (0 when recovery rebuilt the state exactly)."""

    MAX_SIZE: ClassVar[int] = 64 << 20

    k: int
    incarnation: int
    fused: list[tuple[int, int]] = dataclasses.field(metadata={"max": 1_000_000})
    beliefs: dict[int, list[float]]
    classified: list[int]
    refusion_error: float
    recovered_from: int  # measurements pulled from agent logs at (re)start
    restarts_seen: int


# ---------------------------------------------------------------- coverage (issue 17)


@dataclasses.dataclass(frozen=True, slots=True)
class Coverage(Message):
    """``coord/coverage``: the cells the team's wide FOV has seen (runtime/coverage.py), latched.

    ``rows[j]`` is row j (y index) run-length coded: lengths alternating unseen, seen, …, starting
    with unseen, adding up to ``nx``. ``goals``: each robot's current goal (the frontier it chose)."""

    MAX_SIZE: ClassVar[int] = 16 << 20

    version: int
    k: int
    cell: float  # m
    nx: int
    ny: int
    rows: list[list[int]] = dataclasses.field(metadata={"max": 65536})
    goals: dict[int, tuple[float, float]]

    def check(self) -> str | None:
        if len(self.rows) != self.ny:
            return f"{len(self.rows)} rows for ny = {self.ny}"
        for j, r in enumerate(self.rows):
            if any(n < 0 for n in r) or sum(r) != self.nx:
                return f"row {j} does not add up to nx = {self.nx}"
        return None


ALL_MESSAGES: tuple[type[Message], ...] = (
    Tick, Observation, Command, Report, Plan, KnownMap, Done, Status, Control, AgentLog, Truth, CoordState,
    Coverage,
)

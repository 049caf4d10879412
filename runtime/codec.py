"""The wire codec: msgspec Structs as MessagePack maps, validated on decode, errors that name the field.

Every message is a msgpack *map* from field name to value, plus the key ``"_v"`` holding the schema
version. Nested records are maps too; tuples travel as arrays; float32 arrays (scan
angles and ranges) travel as raw little-endian ``bin``. docs/PROTOCOL.md documents the same schema
for clients in other languages.

A message type is declared once, as a frozen :class:`msgspec.Struct` deriving from :class:`Message`
(a nested one from :class:`Record`), with the field types below; msgspec encodes it and checks on
decode what the types say:

- :data:`Int`, :data:`Float`, :data:`Str`, :data:`Index`: bounded ints (|x| ≤ 2⁶²), finite floats (NaN
  and ±inf fall outside the bounds), strings of at most :data:`MAX_STR` characters, indices ≥ 0;
  ``bool`` is not an int and an int is not a bool; an int is accepted where a float is due;
- :data:`Seq` and :data:`Map`: arrays and maps of at most :data:`MAX_LIST` items (a field may say
  otherwise with its own ``Meta(max_length=…)``);
- ``Literal[...]``: one of the values; ``T | None``: nil or T;
- :data:`F32`: a 1-D float32 numpy array (read-only when decoded), carried as raw little-endian bytes,
  at most :data:`MAX_LIST` values, all finite;
- unknown fields are refused; a ``__post_init__`` that raises ``ValueError`` states a constraint
  across fields (it runs when a record is built as well as when it is decoded).

msgspec fills in a field that is absent from the map and has a default, and accepts a map without
the ``"_v"`` tag; the protocol wants every field and the version, so :meth:`Message.decode` also
counts the map's distinct keys, and a nested record may not declare defaults at all.
"""

from __future__ import annotations

import re
import sys
import threading
import typing
from typing import Annotated, Any, ClassVar, TypeVar

import msgspec
import numpy as np
from msgspec import Meta

SCHEMA_VERSION = 1
VERSION_KEY = "_v"
MAX_LIST = 4096  # longest array accepted in any field unless the field says otherwise
MAX_BYTES = 1 << 20  # largest message accepted, and largest bin field
MAX_STR = 256
MAX_INT = 2**62

_T = TypeVar("_T")
_K = TypeVar("_K")
_V = TypeVar("_V")

Int = Annotated[int, Meta(ge=-MAX_INT, le=MAX_INT)]
Index = Annotated[int, Meta(ge=0, le=MAX_INT)]  # a class or condition index
Float = Annotated[float, Meta(ge=-sys.float_info.max, le=sys.float_info.max)]  # finite: NaN fails `ge`
Str = Annotated[str, Meta(max_length=MAX_STR)]
Seq = Annotated[list[_T], Meta(max_length=MAX_LIST)]
Map = Annotated[dict[_K, _V], Meta(max_length=MAX_LIST)]
F32 = np.ndarray  # a 1-D float32 array; raw little-endian bytes on the wire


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


class Record(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A nested record: a map of its fields (no ``"_v"``). It declares no defaults (see above)."""


class Message(Record, frozen=True, tag_field=VERSION_KEY, tag=SCHEMA_VERSION):
    """Base of every top-level message: a frozen Struct encoded as a map with ``"_v"`` first."""

    VERSION: ClassVar[int] = SCHEMA_VERSION
    MAX_SIZE: ClassVar[int] = MAX_BYTES  # largest payload accepted for this message

    def encode(self) -> bytes:
        return _ENCODER.encode(self)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview, key: str = "") -> typing.Self:
        """Decode and validate; raises MessageError naming ``key`` and the field path."""
        if len(payload) > cls.MAX_SIZE:
            raise MessageError(f"message of {len(payload)} bytes exceeds {cls.MAX_SIZE}", key=key)
        try:
            msg = _decoder(cls).decode(payload)
            n_keys = len(_KEYS.decode(payload))
        except msgspec.ValidationError as exc:
            raise _named(str(exc), payload, cls).at(key) from None
        except msgspec.DecodeError as exc:
            raise MessageError(f"not msgpack: {exc}", key=key) from None
        except UnicodeDecodeError as exc:  # msgspec lets a string that is not UTF-8 through as this
            raise MessageError(f"a string that is not UTF-8: {exc.reason} at byte {exc.start}", key=key) from None
        if n_keys != len(cls.__struct_fields__) + 1:
            raise _absent(cls, payload).at(key)
        return msg


_M = TypeVar("_M", bound=Message)


def decoder_of(cls: type[_M]) -> typing.Callable[[bytes, str], _M]:
    """``cls.decode`` (what a subscriber decodes with)."""
    return cls.decode


def _enc_hook(x: Any) -> Any:
    if isinstance(x, np.ndarray) and x.ndim == 1 and x.dtype.kind == "f":
        return np.ascontiguousarray(x, dtype="<f4").tobytes()
    if isinstance(x, np.generic):  # a numpy scalar: its Python value
        return x.item()
    raise TypeError(f"cannot encode a {type(x).__name__} ({x!r:.40})")


def _dec_hook(tp: Any, x: Any) -> Any:
    """msgspec's hook for the types it does not know: only :data:`F32` is ours (msgspec's protocol:
    NotImplementedError for any other type, which msgspec then reports as unsupported)."""
    if tp is not F32:
        raise NotImplementedError(tp)
    if not isinstance(x, bytes):
        raise TypeError(f"expected float32 bytes, got {type(x).__name__}")
    if len(x) % 4:
        raise ValueError(f"float32 bytes of length {len(x)} (not a multiple of 4)")
    if len(x) > 4 * MAX_LIST:
        raise ValueError(f"array longer than {MAX_LIST}")
    a = np.frombuffer(x, dtype="<f4")
    if not np.isfinite(a).all():
        raise ValueError("array holds a non-finite value")
    return a


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_KEYS = msgspec.msgpack.Decoder(dict[str, msgspec.Raw])  # the top-level keys, values left unread


_DECODERS: dict[type, msgspec.msgpack.Decoder] = {}
_BUILDING = threading.Lock()


def prepare(*classes: type) -> None:
    """Make the decoder of each class now, on this thread.

    msgspec works out a Struct type's decoding information when a Decoder of it is first made, in
    Python code that lets other threads run; a thread that decodes meanwhile, with another decoder
    sharing a nested type, can crash the process (a segmentation fault: tests/test_codec_threads.py).
    So the modules that declare messages prepare them when they are imported, before a process starts
    the threads that decode (Zenoh's), and a decoder made later is made under a lock."""
    for cls in classes:
        _decoder(cls)


def _decoder(cls: type) -> msgspec.msgpack.Decoder:
    dec = _DECODERS.get(cls)
    if dec is None:
        with _BUILDING:
            dec = _DECODERS.get(cls)
            if dec is None:
                dec = _DECODERS[cls] = msgspec.msgpack.Decoder(cls, dec_hook=_dec_hook)
    return dec


# ---------------------------------------------------------------- naming a problem (only when there is one)

_ERROR = re.compile(r"(?P<reason>.*?)(?: - at `(?P<at>[^`]*)`(?: in `(?P<inside>[^`]*)`)?)?", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_FINITE = re.compile(r"Expected `float` [<>]= ")


def _value_at(payload: Any, path: str) -> tuple[bool, Any]:
    """(found, value) at ``path`` (``.a[2].b``) in the untyped reading of ``payload``."""
    try:
        x = msgspec.msgpack.decode(payload)
        for name, index in _STEP.findall(path):
            if index == "...":  # msgspec does not say which map key
                return False, None
            x = x[name] if name else x[int(index)]
        return True, x
    except Exception:
        return False, None


def _named(text: str, payload: Any, cls: type[Message]) -> MessageError:
    """A MessageError from msgspec's ``text`` (``Expected `int`, got `str` - at `$.k```)."""
    m = _ERROR.fullmatch(text)
    assert m is not None  # the pattern matches any text
    reason = m["reason"].replace("`object`", "`map`")
    if m["inside"] is not None:  # "at `key` in `$.assignments`": a map key
        path = m["inside"][1:] + ".<key>"
    else:
        path = (m["at"] or "$")[1:]
    missing = re.fullmatch(r"Object missing required field `(.*)`", reason)
    if missing:
        return MessageError("missing field", f"{path}.{missing[1]}")
    if path == "." + VERSION_KEY:
        found, v = _value_at(payload, path)
        return MessageError(f"schema version {v!r}, expected {cls.VERSION}", path)
    if _FINITE.match(reason):
        found, v = _value_at(payload, path)
        reason = f"expected a finite float, got {v!r}" if found else "expected a finite float"
    return MessageError(reason, path)


def _absent(cls: type[Message], payload: Any) -> MessageError:
    """The error of a map that decoded but lacks ``"_v"`` or a field with a default."""
    _, x = _value_at(payload, "")
    keys = set(x) if isinstance(x, dict) else set()
    if VERSION_KEY not in keys:
        return MessageError(f"schema version None, expected {cls.VERSION}", "." + VERSION_KEY)
    absent = [name for name in cls.__struct_fields__ if name not in keys]
    return MessageError("missing field", "." + absent[0]) if absent else MessageError("malformed map")

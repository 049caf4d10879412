"""What the codec tests share: every wire message kind (``KINDS``) and record (``RECORDS``) of
runtime/messages.py, found by subclassing so that a new one cannot be forgotten, and a generator of
random valid instances (``instance``) with an equality that tells a list from a tuple and compares
float32 arrays by value (``same``)."""

from __future__ import annotations

import types
import typing
from typing import Any, Literal

import msgspec
import numpy as np

from hysense.runtime import messages as m
from hysense.runtime.messages import F32

KEY = "hs/r1/robot/0/cmd"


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
        return instance(tp, rng)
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


def instance(cls: type, rng: np.random.Generator) -> Any:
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


def same(a: Any, b: Any) -> bool:
    """Equality of exactly the same types (a list is not a tuple, an int not a float), with float32
    arrays compared by value (``==`` on a Struct holding arrays is ambiguous)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and np.array_equal(a, b)
    if type(a) is not type(b):
        return False
    if isinstance(a, msgspec.Struct):
        return all(same(getattr(a, f), getattr(b, f)) for f in a.__struct_fields__)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    return bool(a == b)

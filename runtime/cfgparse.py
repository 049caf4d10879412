"""Typed configuration from TOML or JSON tables: the checks every scenario section goes through.

A section is a frozen dataclass; :func:`build_section` checks a table against its field annotations
(floats finite, ints not bools, Literals by value, tuples by length, lists of any length kept as
tuples: ``list[X]`` or ``tuple[X, ...]``, unknown keys refused) and names the file and the dotted
field of the first problem in a :class:`ScenarioError`. ``--set KEY=VALUE``
overrides are parsed as TOML values (:func:`parse_override`) and applied to the raw tables before
the checks (:func:`apply_override`), so an override is checked like the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal


class ScenarioError(ValueError):
    """A scenario that cannot run: names the file, the field and what was expected."""

    def __init__(self, source: str, field: str, expected: str):
        self.source, self.field, self.expected = source, field, expected
        super().__init__(f"{source}: {field}: {expected}")


def describe(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true or false"
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(a) for a in args if a is not type(None))
    if origin is tuple and args[1:] == (Ellipsis,):
        return f"a list of {describe(args[0])}s".replace("as ", "")
    if origin is tuple:
        return f"a list of {len(args)} numbers"
    if origin is list:
        return f"a list of {describe(args[0])}s".replace("as ", "")
    return str(tp)


def coerce(tp: Any, x: Any, src: str, path: str) -> Any:
    """Check ``x`` against annotation ``tp``; return it normalised (tuples for lists)."""
    bad = ScenarioError(src, path, f"expected {describe(tp)}, got {x!r}"[:300])
    if tp is float:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise bad
        return float(x)
    if tp is int:
        if isinstance(x, bool) or not isinstance(x, int):
            if isinstance(x, float) and x.is_integer():
                return int(x)
            raise bad
        return x
    if tp is str:
        if not isinstance(x, str):
            raise bad
        return x
    if tp is bool:
        if not isinstance(x, bool):
            raise bad
        return x
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Literal:
        if x not in args:
            raise bad
        return x
    if origin in (typing.Union, types.UnionType):
        if x is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(a, x, src, path)
            except ScenarioError:
                continue
        raise bad
    if origin is tuple and args[1:] == (Ellipsis,):  # tuple[X, ...]: a list of any length, as list[X]
        origin, args = list, args[:1]
    if origin is tuple:
        if not isinstance(x, (list, tuple)) or len(x) != len(args):
            raise bad
        return tuple(coerce(a, v, src, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, x, strict=True)))
    if origin is list:
        if not isinstance(x, (list, tuple)):
            raise bad
        return tuple(coerce(args[0], v, src, f"{path}[{i}]") for i, v in enumerate(x))
    raise TypeError(tp)


def build_section(cls: type, data: Any, src: str, path: str) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(src, path, f"expected a table, got {data!r}"[:200])
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ScenarioError(src, f"{path}.{key}", f"unknown key; expected one of {', '.join(sorted(names))}")
    values = {k: coerce(hints[k], v, src, f"{path}.{k}") for k, v in data.items()}
    return cls(**values)


def get_path(d: dict, dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        cur = cur[part]
    return cur


def parse_override(text: str) -> tuple[str, Any]:
    """``planner.l0=1.5`` → ("planner.l0", 1.5). Values are TOML values; bare words are strings."""
    if "=" not in text:
        raise ScenarioError("--set", text, "expected KEY=VALUE, e.g. planner.l0=1.5")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"x = {raw}")["x"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def apply_override(raw: dict, key: str, value: Any, sections: dict[str, type]) -> None:
    """Set ``key`` (``section.leaf`` of ``sections``, or ``name``) in the raw table ``raw``."""
    parts = key.split(".")
    section = ".".join(parts[:-1])
    leaf = parts[-1]
    if section == "" and leaf in ("name",):
        raw[leaf] = value
        return
    cls = sections.get(section)
    if cls is None:
        raise ScenarioError("--set", key, "no such scenario section; expected one of: " + ", ".join(sections))
    if leaf not in {f.name for f in dataclasses.fields(cls)}:
        valid = sorted(f"{section}.{f.name}" for f in dataclasses.fields(cls))
        raise ScenarioError("--set", key, "no such scenario key; expected one of: " + ", ".join(valid))
    cur = raw
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[leaf] = value


def read_raw(path: str | Path) -> dict:
    p = Path(path)
    src = str(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror or exc}") from None
    try:
        if p.suffix == ".json":
            return json.loads(text)
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ScenarioError(src, "(syntax)", f"not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}") \
            from None

"""The registry of policies (scenario ``mission.policy``): every policy is declared here or in another
installed package, once, and everything that names policies reads it: the scenario's check of
``mission.policy``, ``hysense run --policy``, the sweep's conditions, the coordinator's assignment, the
agent's ordering and the docs' table of policies (``policy_table``, checked against docs/SCENARIO.md by a
test).

A :class:`Policy` is

- ``rule``: the coordinator's assignment rule, ``rule(coord, robots, cands, dist) -> {robot: [target, …]}``
  with ``coord`` the coordinator (coordinator/core.py's ``Coordinator``: its registry, configuration,
  random stream and current assignment), ``robots`` the live robots with a position, ``cands`` the
  candidate targets (unclassified, known geometry, under ``coordinator.max_reads``) and ``dist`` their
  (robots × cands) distances. ``None``: no assignment at all (every robot explores). A callable, or a
  ``"module:attribute"`` reference resolved when the coordinator first needs it (the built-in rules live in
  coordinator/, which this layer may not import);
- ``ordering``: how the agent weighs its assigned targets in (17): ``"value"`` by the plan's V(j),
  ``"flat"`` by V(j) ≡ 1, ``"lawnmower"`` not at all (it drives its strip's lanes, agents/policies.py);
- ``plan_value``: the V(j) the coordinator publishes in the plan, ``plan_value(coord, target) -> float``
  (reference or callable; ``None``: the target's information value);
- ``params``: the policy's own parameters and their defaults, set in a scenario's ``[policy]`` table or
  with ``--set policy.KEY=VALUE`` and read by the rule as ``coord.policy_params``; a built-in policy reads
  ``coordinator.*`` keys instead and names them in ``keys``.

A policy of another package is an entry point of group ``hysense.policies`` whose name is the policy's
name and whose object is a :class:`Policy` (docs/EXTENDING.md). Plug-ins are listed by name without being
imported; one is imported when it is asked for, in every process that asks (the launcher's scenario check,
the coordinator, each agent), so it must be installed where they run. A broken plug-in (it does not
import, or is not a Policy of its entry point's name) is refused with one line naming the entry point.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
from collections.abc import Callable, Mapping
from typing import Any, Literal

GROUP = "hysense.policies"  # the entry-point group of policies in other packages
ORDERINGS = ("value", "flat", "lawnmower")
Ordering = Literal["value", "flat", "lawnmower"]
ParamValue = bool | int | float | str


class PolicyError(ValueError):
    """An unknown policy name, or a plug-in that cannot be used; the message is one line."""


@dataclasses.dataclass(frozen=True)
class Policy:
    name: str
    summary: str  # what it is, one sentence for the docs' table and ``hysense policies``
    rule: Callable[..., dict[int, list[int]]] | str | None
    ordering: Ordering = "value"
    plan_value: Callable[..., float] | str | None = None
    params: Mapping[str, ParamValue] = dataclasses.field(default_factory=dict)
    keys: tuple[str, ...] = ()  # the scenario keys (beyond [policy]) a built-in policy reads
    source: str = "built-in"  # "built-in", or the entry point it came from

    def problem(self) -> str | None:
        """What is wrong with this declaration, or None."""
        if not self.name or not isinstance(self.name, str):
            return "its name is empty"
        if self.ordering not in ORDERINGS:
            return f"ordering {self.ordering!r} is not one of {', '.join(ORDERINGS)}"
        for what, v in (("rule", self.rule), ("plan_value", self.plan_value)):
            if v is not None and not callable(v) and not (isinstance(v, str) and ":" in v):
                return f"{what} is neither a callable nor a 'module:attribute' reference"
        for key, default in dict(self.params).items():
            if not isinstance(key, str) or not isinstance(default, (bool, int, float, str)):
                return f"parameter {key!r}: expected a name with a bool, int, float or str default, got {default!r}"
        return None


_COORD = "hysense.coordinator.rules"  # where the built-in rules live (the one module named in a string)

BUILTIN: tuple[Policy, ...] = (
    Policy("info", "the paper's method: every target to its nearest robot (or the Hungarian rule with "
           "`coordinator.assignment = \"hungarian\"`), the agent weighing its targets by their information "
           "value V(j) in (17)", f"{_COORD}:info", "value",
           keys=("coordinator.assignment", "coordinator.beta", "coordinator.max_per_robot",
                 "coordinator.hysteresis")),
    Policy("info-flat", "the paper's row 3: the same method with V ≡ 1 wherever V enters (the coordinator's "
           "rule and the agent's ordering)", f"{_COORD}:info_flat", "flat", keys=("coordinator.beta",)),
    Policy("info-gain", "ours, beyond the paper: expected information per metre, one target per robot, with "
           "the value of a 2nd or 3rd reading, readings below `coordinator.v_min` skipped",
           f"{_COORD}:info_gain", "value", keys=("coordinator.v_min", "coordinator.gain_offset")),
    Policy("info-voi", "ours: the expected rise in correctly classified targets of a reading, less its "
           "distance at the rate of the best next step", f"{_COORD}:info_voi", "value",
           keys=("coordinator.gain_offset",)),
    Policy("info-tau", "ours: the expected rise of the score (targets confirmed at τ less "
           "`mission.wrong_cost` × wrong) of 1–3 more accurate readings and the wide readings their route "
           "brings, with λ over its posterior, per metre of that route; the plan's V(j) is the best expected "
           "score rise per accurate reading", f"{_COORD}:info_tau", "value",
           plan_value=f"{_COORD}:tau_plan_value",
           keys=("coordinator.tau_offset", "coordinator.tau_secondary", "coordinator.tau_wide")),
    Policy("explore-only", "the other reading of the paper's \"random search\": no assignment, every robot "
           "explores by (16) and its accurate FOV measures whatever it meets", None, "flat"),
    Policy("random-assignment", "a random target anywhere on the map, kept until it is classified; discards "
           "distance as well as information (not the paper's row 3)", f"{_COORD}:random_assignment", "flat"),
    Policy("greedy-nearest", "one target per robot, the nearest one the stopping rule still needs",
           f"{_COORD}:greedy_nearest", "flat"),
    Policy("lawnmower", "coverage without targets: the workspace split into one vertical strip per robot, "
           "each driven in lanes one accurate FOV apart (boustrophedon), measuring what it passes", None,
           "lawnmower"),
)
ALIASES = {"random": "random-assignment"}  # old name → name
_BUILTIN = {p.name: p for p in BUILTIN}
_LOADED: dict[str, Policy] = {}


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    eps: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        if ep.name in _BUILTIN or ep.name in ALIASES:
            raise PolicyError(f"plug-in policy {_ep_text(ep)}: {ep.name!r} is a built-in policy's name")
        eps.setdefault(ep.name, ep)  # the first on sys.path, as importlib finds modules
    return eps


def _ep_text(ep: importlib.metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    where = f" of {dist.name}" if dist is not None else ""
    return f"entry point {ep.name} = {ep.value} (group {GROUP}{where})"


def names() -> list[str]:
    """Every policy's name: the built-ins, then the plug-ins installed (not imported)."""
    return [*_BUILTIN, *sorted(set(_entry_points()) - set(_BUILTIN))]


def canonical(name: str) -> str:
    return ALIASES.get(name, name)


def get(name: str) -> Policy:
    """The policy of this name (an alias resolved; a plug-in imported on first use). Raises PolicyError
    naming the known policies, or the entry point of a broken plug-in."""
    name = canonical(name)
    if name in _BUILTIN:
        return _BUILTIN[name]
    if name in _LOADED:
        return _LOADED[name]
    eps = _entry_points()
    ep = eps.get(name)
    if ep is None:
        raise PolicyError(f"unknown policy {name!r}; expected one of {', '.join(names())}")
    try:
        obj = ep.load()
    except Exception as exc:  # noqa: BLE001 - whatever a plug-in's import raises, it is refused the same way
        raise PolicyError(f"plug-in policy {_ep_text(ep)} cannot be loaded: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    if not isinstance(obj, Policy):
        raise PolicyError(f"plug-in policy {_ep_text(ep)}: expected a runtime.policies.Policy, got "
                          f"{type(obj).__name__}")
    if obj.name != name:
        raise PolicyError(f"plug-in policy {_ep_text(ep)}: the Policy is named {obj.name!r}, not {name!r}")
    problem = obj.problem()
    if problem:
        raise PolicyError(f"plug-in policy {_ep_text(ep)}: {problem}")
    obj = dataclasses.replace(obj, source=_ep_text(ep))
    _LOADED[name] = obj
    return obj


def resolve(ref: Callable[..., Any] | str, what: str) -> Callable[..., Any]:
    """A rule or plan value: the callable itself, or the attribute a ``"module:attribute"`` reference
    names (imported now). Raises PolicyError naming the reference."""
    if callable(ref):
        return ref
    try:
        obj = importlib.metadata.EntryPoint(name=what, value=ref, group=GROUP).load()
    except Exception as exc:  # noqa: BLE001 - one line, whatever the import raised
        raise PolicyError(f"{what} {ref!r} cannot be loaded: {type(exc).__name__}: {exc}") from None
    if not callable(obj):
        raise PolicyError(f"{what} {ref!r} is not callable")
    return obj


def check_params(policy: Policy, given: Mapping[str, Any]) -> dict[str, ParamValue]:
    """The policy's parameters: its defaults with ``given`` over them, each of its default's type.
    Raises PolicyError naming a key the policy does not have or a value of the wrong type."""
    out = dict(policy.params)
    for k, v in given.items():
        if k not in out:
            known = ", ".join(f"policy.{p}" for p in out) or "none"
            raise PolicyError(f"policy.{k}: policy {policy.name!r} has no such parameter; it has {known}")
        d = out[k]
        if isinstance(d, bool) or isinstance(v, bool):
            ok = isinstance(v, bool) and isinstance(d, bool)
        elif isinstance(d, float):
            ok = isinstance(v, (int, float))
            v = float(v) if ok else v
        else:
            ok = isinstance(v, type(d))
        if not ok:
            raise PolicyError(f"policy.{k}: expected a {type(d).__name__} (default {d!r}), got {v!r}")
        out[k] = v
    return out


def policy_table() -> str:
    """docs/SCENARIO.md's table of the built-in policies (a test checks the file holds it)."""
    lines = ["| policy | coordinator's rule | agent's ordering (17) | reads | what it is |", "|---|---|---|---|---|"]
    for p in BUILTIN:
        rule = "none (no assignment)" if p.rule is None else f"`{str(p.rule).rpartition(':')[2]}`"
        keys = ", ".join(f"`{k}`" for k in p.keys) or "–"
        lines.append(f"| `{p.name}` | {rule} | {p.ordering} | {keys} | {p.summary} |")
    return "\n".join(lines) + "\n"

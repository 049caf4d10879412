"""Scenario files: TOML (or the resolved JSON the launcher writes), validated before anything starts.

``load_scenario(path, seed=None, overrides=[...])`` reads the file, applies ``--set`` overrides
(``planner.l0=1.5``), checks every field, draws what the seed decides (a generated map, random start
poses, true classes) and returns a frozen :class:`Scenario`. The same (file, seed, overrides) give the
same scenario in every process, on every machine. ``Scenario.public()`` is the view for agents and
the coordinator: no true classes, and only the targets known a priori.

The sections' dataclasses are runtime/sections.py's; every section and key is documented with its
unit and default in docs/SCENARIO.md. The typed checks
of a section are runtime/cfgparse.py's; the checks across sections and what the seed resolves are
runtime/scenario_checks.py's.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hysense.runtime import geometry as geo
from hysense.runtime import policies
from hysense.runtime.cfgparse import (
    ScenarioError,
    apply_override,
    build_section,
    coerce,
    get_path,
    parse_override,
    read_raw,
)
from hysense.runtime.scenario_checks import (
    check_map,
    check_policy,
    check_sections,
    name_or_index,
    parse_target_prior,
    resolve_prior_knowledge,
    resolve_starts,
    set_policy_param,
    unique,
)
from hysense.runtime.sections import (
    AccurateCfg,
    CoordinatorCfg,
    GenerateCfg,
    MissionCfg,
    Obstacle,
    PlannerCfg,
    PriorCfg,
    RobotsCfg,
    SensorModelCfg,
    Target,
    WideCfg,
    WorldCfg,
)

# ------------------------------------------------------------------------------ the scenario


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    seed: int
    world: WorldCfg
    robots: RobotsCfg
    wide: WideCfg
    accurate: AccurateCfg
    sensor_model: SensorModelCfg
    planner: PlannerCfg
    coordinator: CoordinatorCfg
    mission: MissionCfg
    prior: PriorCfg
    obstacles: tuple[Obstacle, ...]
    targets: tuple[Target, ...]
    starts: tuple[tuple[float, float, float], ...]
    faults: tuple[str, ...] = ()
    generate: GenerateCfg | None = None
    public_view: bool = False
    policy_params: tuple[tuple[str, Any], ...] = ()  # the policy's own parameters ([policy]), defaults filled in

    # ---- derived
    def known_target_ids(self) -> list[int]:
        return _ids(self.prior.targets, [t.id for t in self.targets])

    def known_obstacle_ids(self) -> list[int]:
        return _ids(self.prior.obstacles, [o.id for o in self.obstacles])

    def true_classes(self) -> dict[int, int]:
        """Every target's true class (loading draws the ones the file leaves unset; the public view has none)."""
        return {t.id: _resolved(t.true_class, "true class", t.id) for t in self.targets}

    def true_conditions(self) -> dict[int, int]:
        """Every target's λ (loading draws the ones the file leaves unset; the public view has only the known)."""
        return {t.id: _resolved(t.condition, "condition", t.id) for t in self.targets}

    def public(self) -> Scenario:
        """The view for agents and the coordinator: no truth."""
        known_t = set(self.known_target_ids())
        targets = tuple(dataclasses.replace(t, true_class=None, condition=t.condition if t.condition_known else None)
                        for t in self.targets if t.id in known_t)
        known_o = set(self.known_obstacle_ids())
        obstacles = tuple(o for o in self.obstacles if o.id in known_o)
        # prior.targets stays "all" only when every target is known a priori (a budget mission may then end
        # once all are classified); otherwise it lists the known ones, which are the public targets
        known = "all" if self.prior.targets == "all" else tuple(sorted(known_t))
        return dataclasses.replace(self, targets=targets, obstacles=obstacles, public_view=True,
                                   prior=PriorCfg(targets=known, obstacles="all", conditions=self.prior.conditions))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict that ``load_scenario`` reads back to an equal Scenario."""
        d = _to_plain(dataclasses.asdict(self))
        d["robots"]["starts"] = [list(s) for s in self.starts]
        d["policy"] = dict(d.pop("policy_params"))
        for key in ("starts", "public_view", "source", "generate", "seed"):
            d.pop(key, None)
        d["sensors"] = {"wide": d.pop("wide"), "accurate": d.pop("accurate")}
        d["world"]["seed"] = self.seed
        for t in d["targets"]:
            t["class"] = t.pop("true_class", None)
            for key in ("class", "prior", "condition", "survey"):
                if t[key] is None:
                    del t[key]
            if "condition" not in t:
                del t["condition_known"]
        d["public"] = self.public_view
        return d

    def write_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))


def _resolved(value: int | None, what: str, target: int) -> int:
    if value is None:
        raise ValueError(f"target {target} has no {what}: the public view of the scenario has none")
    return int(value)


def _ids(spec: str | tuple[int, ...], all_ids: list[int]) -> list[int]:
    if isinstance(spec, str):
        return list(all_ids) if spec == "all" else []  # "all" or "none" (the checks refuse any other word)
    return [i for i in all_ids if i in set(spec)]


def _to_plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_plain(v) for v in x]
    return x


# ------------------------------------------------------------------------------ parsing

_SECTIONS: dict[str, type] = {
    "world": WorldCfg,
    "robots": RobotsCfg,
    "sensors.wide": WideCfg,
    "sensors.accurate": AccurateCfg,
    "sensor_model": SensorModelCfg,
    "planner": PlannerCfg,
    "coordinator": CoordinatorCfg,
    "mission": MissionCfg,
    "prior": PriorCfg,
    "generate": GenerateCfg,
}
_TOP_KEYS = {"name", "world", "robots", "sensors", "sensor_model", "planner", "coordinator", "mission",
             "prior", "generate", "obstacles", "targets", "faults", "public", "description", "policy"}


def valid_keys() -> list[str]:
    """Every ``section.key`` that ``--set`` accepts."""
    return sorted(f"{s}.{f.name}" for s, c in _SECTIONS.items() for f in dataclasses.fields(c))


def load_scenario(path: str | Path, seed: int | None = None, overrides: list[str] | None = None) -> Scenario:
    """Read, override, validate and resolve a scenario. Raises ScenarioError on any problem."""
    raw = read_raw(path)
    for text in overrides or []:
        key, value = parse_override(text)
        if not set_policy_param(raw, key, value, str(path)):
            apply_override(raw, key, value, _SECTIONS)
    return build_scenario(raw, str(path), seed)


def build_scenario(raw: dict, src: str, seed: int | None = None) -> Scenario:
    for key in raw:
        if key not in _TOP_KEYS:
            raise ScenarioError(src, key, f"unknown section; expected one of {', '.join(sorted(_TOP_KEYS))}")
    sections: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        try:
            data = get_path(raw, name)
        except (KeyError, TypeError):
            data = None
        if name == "generate":
            sections[name] = None if data is None else build_section(cls, data, src, name)
        else:
            sections[name] = build_section(cls, data if data is not None else {}, src, name)
    sensors = raw.get("sensors", {})
    if isinstance(sensors, dict):
        for k in sensors:
            if k not in ("wide", "accurate"):
                raise ScenarioError(src, f"sensors.{k}", "unknown sensor; expected wide or accurate")
    world: WorldCfg = sections["world"]
    if seed is not None:
        world = dataclasses.replace(world, seed=int(seed))
    seed_v = world.seed
    check_sections(sections, world, src)
    mission: MissionCfg = sections["mission"]
    policy_params = check_policy(mission, raw.get("policy", {}), src)
    sections["mission"] = dataclasses.replace(mission, policy=policies.canonical(mission.policy))  # an alias named

    gen: GenerateCfg | None = sections["generate"]
    rng_map = np.random.default_rng(np.random.SeedSequence([seed_v, 1]))
    if gen is not None and ("obstacles" in raw or "targets" in raw) and not raw.get("public"):
        raise ScenarioError(src, "generate", "a generated map cannot also list [[obstacles]] or [[targets]]")
    if gen is not None and not raw.get("public"):
        from hysense.runtime.mapgen import generate_map

        try:
            obstacles, targets = generate_map(gen, world.size, rng_map)
        except ScenarioError as exc:  # name this file, not the generator
            raise ScenarioError(src, exc.field, exc.expected) from None
    else:
        obstacles = _parse_obstacles(raw.get("obstacles", []), src)
        targets = _parse_targets(raw.get("targets", []), src, sections["sensor_model"])
    robots: RobotsCfg = sections["robots"]
    check_map(obstacles, targets, world, src)
    prior: PriorCfg = sections["prior"]
    for fld, objs in (("targets", targets), ("obstacles", obstacles)):
        spec = getattr(prior, fld)
        if isinstance(spec, str) and spec not in ("all", "none"):
            raise ScenarioError(src, f"prior.{fld}", f"expected \"all\", \"none\" or a list of ids, got {spec!r}")
        if not isinstance(spec, str):
            ids = {o.id for o in objs}
            for i in spec:
                if i not in ids:
                    raise ScenarioError(src, f"prior.{fld}", f"id {i} is not a {fld[:-1]} of this scenario")
    coord: CoordinatorCfg = sections["coordinator"]
    if not raw.get("public") and coord.goal > len(targets):
        raise ScenarioError(src, "coordinator.goal", f"goal {coord.goal} exceeds the {len(targets)} targets")
    # truth drawn from the seed: classes of targets that do not fix theirs
    sm: SensorModelCfg = sections["sensor_model"]
    rng_cls = np.random.default_rng(np.random.SeedSequence([seed_v, 2]))
    drawn = rng_cls.choice(len(sm.classes), size=max(len(targets), 1), p=np.asarray(sm.prior))
    if not raw.get("public"):
        targets = tuple(t if t.true_class is not None else dataclasses.replace(t, true_class=int(drawn[i]))
                        for i, t in enumerate(targets))
    targets = resolve_prior_knowledge(targets, prior, sm, seed_v, bool(raw.get("public")))
    starts = resolve_starts(robots, obstacles, targets, world, src, seed_v)
    faults = raw.get("faults", [])
    if not isinstance(faults, list):
        raise ScenarioError(src, "faults", "expected an array of tables [[faults]] with key spec")
    fault_specs = []
    for i, f in enumerate(faults):
        if isinstance(f, dict) and isinstance(f.get("spec"), str) and set(f) == {"spec"}:
            fault_specs.append(f["spec"])
        elif isinstance(f, str):
            fault_specs.append(f)
        else:
            raise ScenarioError(src, f"faults[{i}]", "expected a table with one key spec = \"kill:agent:1@30\"")
    name = raw.get("name", Path(src).stem)
    if not isinstance(name, str):
        raise ScenarioError(src, "name", "expected a string")
    return Scenario(
        name=name, source=src, seed=seed_v, world=world, robots=robots, wide=sections["sensors.wide"],
        accurate=sections["sensors.accurate"], sensor_model=sm, planner=sections["planner"],
        coordinator=coord, mission=sections["mission"], prior=prior, obstacles=obstacles,
        targets=targets, starts=starts, faults=tuple(fault_specs), generate=gen,
        public_view=bool(raw.get("public", False)), policy_params=policy_params,
    )


def _parse_poly(src: str, path: str, pts: Any) -> tuple[tuple[float, float], ...]:
    problem = geo.polygon_problem(pts)
    if problem:
        raise ScenarioError(src, path, problem)
    return tuple((float(x), float(y)) for x, y in geo.as_poly(pts))


def _parse_obstacles(items: Any, src: str) -> tuple[Obstacle, ...]:
    if not isinstance(items, list):
        raise ScenarioError(src, "obstacles", "expected an array of tables [[obstacles]]")
    out = []
    for i, o in enumerate(items):
        path = f"obstacles[{i}]"
        if not isinstance(o, dict):
            raise ScenarioError(src, path, "expected a table with polygon")
        extra = set(o) - {"id", "polygon"}
        if extra:
            raise ScenarioError(src, f"{path}.{sorted(extra)[0]}", "unknown key; expected id, polygon")
        if "polygon" not in o:
            raise ScenarioError(src, f"{path}.polygon", "missing; expected [[x, y], …] in m")
        oid = coerce(int, o.get("id", i), src, f"{path}.id")
        out.append(Obstacle(oid, _parse_poly(src, f"{path}.polygon", o["polygon"])))
    unique(src, "obstacles", [o.id for o in out])
    return tuple(out)


def _parse_targets(items: Any, src: str, sm: SensorModelCfg) -> tuple[Target, ...]:
    if not isinstance(items, list):
        raise ScenarioError(src, "targets", "expected an array of tables [[targets]]")
    out = []
    for i, t in enumerate(items):
        path = f"targets[{i}]"
        if not isinstance(t, dict):
            raise ScenarioError(src, path, "expected a table with polygon and z_range")
        extra = set(t) - _TARGET_KEYS
        if extra:
            raise ScenarioError(src, f"{path}.{sorted(extra)[0]}",
                                f"unknown key; expected one of {', '.join(sorted(_TARGET_KEYS))}")
        if "polygon" not in t:
            raise ScenarioError(src, f"{path}.polygon", "missing; expected [[x, y], …] in m")
        tid = coerce(int, t.get("id", i), src, f"{path}.id")
        z = coerce(tuple[float, float], t.get("z_range", [0.0, 1.0]), src, f"{path}.z_range")
        if not 0 <= z[0] < z[1]:
            raise ScenarioError(src, f"{path}.z_range", f"expected 0 ≤ low < high in m, got {list(z)}")
        cls = name_or_index(t.get("class"), sm.classes, src, f"{path}.class", "class")
        out.append(Target(tid, _parse_poly(src, f"{path}.polygon", t["polygon"]), z, cls,
                          **parse_target_prior(t, src, path, sm)))
    unique(src, "targets", [t.id for t in out])
    return tuple(out)


_TARGET_KEYS = {"id", "polygon", "z_range", "class", "prior", "condition", "condition_known", "survey"}

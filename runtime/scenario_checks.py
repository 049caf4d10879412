"""The checks and resolution of a scenario that span sections: sensor tables, the map, the robots'
start poses and each target's prior knowledge (runtime/scenario.py's ``build_scenario`` calls them).

A check raises :class:`runtime.cfgparse.ScenarioError` naming the file, the field and what was
expected; a resolution draws what the seed decides (start poses from stream 3, λ and the survey per
target from runtime/prior.py's streams), so every process resolves the same scenario.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hysense.runtime import geometry as geo
from hysense.runtime import policies
from hysense.runtime.cfgparse import ScenarioError, coerce

if TYPE_CHECKING:
    from hysense.runtime.sections import (
        AccurateCfg,
        CoordinatorCfg,
        MissionCfg,
        Obstacle,
        PlannerCfg,
        PriorCfg,
        RobotsCfg,
        SensorModelCfg,
        Target,
        WorldCfg,
    )


GROUND_CLEARANCE = 0.5  # m: a target whose band starts below this collides with robots


def _check_positive(src: str, section: str, obj: Any, names: list[str], allow_zero: bool = False) -> None:
    for n in names:
        v = getattr(obj, n)
        if v < 0 or (v == 0 and not allow_zero):
            raise ScenarioError(src, f"{section}.{n}", f"expected a {'non-negative' if allow_zero else 'positive'} "
                                                       f"value, got {v}")


def _check_table(src: str, field: str, table: Any, nl: int, nx: int, nz: int) -> None:
    a = np.asarray(table, dtype=float)
    if a.shape != (nl, nx, nz):
        raise ScenarioError(src, field, f"expected shape [conditions={nl}][classes={nx}][z={nz}], got "
                                        f"{list(a.shape)}")
    if np.any(a < 0):
        raise ScenarioError(src, field, "probabilities must be ≥ 0")
    sums = a.sum(axis=2)
    if not np.allclose(sums, 1.0, atol=1e-6):
        li, xi = np.argwhere(~np.isclose(sums, 1.0, atol=1e-6))[0]
        raise ScenarioError(src, f"{field}[{li}][{xi}]", f"p(z | x, λ) must sum to 1, sums to {sums[li, xi]:.6g}")


def check_sections(s: dict[str, Any], world: WorldCfg, src: str) -> None:
    _check_positive(src, "world", world, ["dt", "time_limit", "step_timeout", "command_timeout", "startup_timeout"])
    if world.substeps < 1:
        raise ScenarioError(src, "world.substeps", "expected an integer ≥ 1")
    if world.size[0] <= 0 or world.size[1] <= 0:
        raise ScenarioError(src, "world.size", "expected two positive lengths [W, H] in m")
    r: RobotsCfg = s["robots"]
    _check_positive(src, "robots", r, ["radius", "mass", "v_max", "w_max", "a_max", "alpha_max", "tau_v"])
    if r.count < 1 or r.count > 4096:
        raise ScenarioError(src, "robots.count", f"expected 1 to 4096 robots, got {r.count}")
    _check_positive(src, "sensors.wide", s["sensors.wide"], ["range", "fov", "interval"])
    _check_positive(src, "sensors.wide", s["sensors.wide"], ["min_baseline"], allow_zero=True)
    if s["sensors.wide"].rays < 1:
        raise ScenarioError(src, "sensors.wide.rays", "expected at least 1 ray")
    if s["sensors.wide"].fov > 2 * math.pi:
        raise ScenarioError(src, "sensors.wide.fov", "expected at most 2π rad")
    acc: AccurateCfg = s["sensors.accurate"]
    _check_positive(src, "sensors.accurate", acc, ["range", "interval", "half_angle"])
    _check_positive(src, "sensors.accurate", acc, ["min_baseline"], allow_zero=True)
    passes = s["prior"].survey_passes
    if passes is not None and not 0 <= passes[0] <= passes[1]:
        raise ScenarioError(src, "prior.survey_passes", f"expected [LO, HI] with 0 ≤ LO ≤ HI, got {list(passes)}")
    if not acc.half_angle < math.pi / 2:
        raise ScenarioError(src, "sensors.accurate.half_angle", "expected a half angle below π/2")
    if abs(acc.elevation) >= math.pi / 2:
        raise ScenarioError(src, "sensors.accurate.elevation", "expected |elevation| < π/2")
    sm: SensorModelCfg = s["sensor_model"]
    nx, nl = len(sm.classes), len(sm.conditions)
    if nx < 2:
        raise ScenarioError(src, "sensor_model.classes", "expected at least 2 classes")
    if nl < 1:
        raise ScenarioError(src, "sensor_model.conditions", "expected at least 1 condition")
    for fld, n in (("prior", nx), ("condition_prior", nl)):
        p = np.asarray(getattr(sm, fld), dtype=float)
        if p.shape != (n,):
            raise ScenarioError(src, f"sensor_model.{fld}", f"expected {n} probabilities, got {len(p)}")
        if np.any(p < 0) or not math.isclose(p.sum(), 1.0, abs_tol=1e-6):
            raise ScenarioError(src, f"sensor_model.{fld}", f"expected probabilities ≥ 0 summing to 1, sums to "
                                                            f"{p.sum():.6g}")
    nz = np.asarray(sm.accurate).shape[-1] if np.asarray(sm.accurate).ndim == 3 else nx
    for fld in ("wide", "accurate"):
        _check_table(src, f"sensor_model.{fld}", getattr(sm, fld), nl, nx, nz)
    pl: PlannerCfg = s["planner"]
    _check_positive(src, "planner", pl, ["a", "c", "a_w", "e", "f", "h", "l", "g", "e_r", "f_r", "eta1", "rho0",
                                         "epsilon", "horizon", "sim_dt", "replan_period"])
    _check_positive(src, "planner", pl, ["b", "d", "m", "k", "k1", "k2", "l0", "min_step", "kappa", "margin",
                                         "rho_safe"],
                    allow_zero=True)
    if pl.samples < 1:
        raise ScenarioError(src, "planner.samples", "expected at least 1 sample per update")
    c: CoordinatorCfg = s["coordinator"]
    if not 0.5 <= c.tau < 1.0:
        raise ScenarioError(src, "coordinator.tau", f"expected 0.5 ≤ τ < 1, got {c.tau}")
    if c.goal < 1:
        raise ScenarioError(src, "coordinator.goal", "expected a goal of at least 1 target")
    if c.max_per_robot < 1:
        raise ScenarioError(src, "coordinator.max_per_robot", "expected at least 1")
    _check_positive(src, "coordinator", c, ["beta", "hysteresis", "v_min"], allow_zero=True)
    _check_positive(src, "coordinator", c, ["gain_offset", "coverage_cell"])
    if c.max_reads is not None and c.max_reads < 1:
        raise ScenarioError(src, "coordinator.max_reads", f"expected at least 1 reading (leave it out for no cap), "
                                                          f"got {c.max_reads}")
    check_mission(s["mission"], world, src)


def check_mission(m: MissionCfg, world: WorldCfg, src: str) -> None:
    """A budget stop needs a budget (distance, time or both), each positive; a time budget the time limit
    cannot cut short. Budgets are read only with ``stop = "budget"``."""
    for fld in ("budget", "budget_time"):
        v = getattr(m, fld)
        if v is not None and not v > 0:
            what = "distance in m" if fld == "budget" else "time in s"
            raise ScenarioError(src, f"mission.{fld}", f"expected a positive {what}, got {v}")
    if m.wrong_cost < 0:
        raise ScenarioError(src, "mission.wrong_cost", f"expected a non-negative cost, got {m.wrong_cost}")
    if m.stop != "budget":
        return
    if m.budget is None and m.budget_time is None:
        raise ScenarioError(src, "mission.budget", 'stop = "budget" needs mission.budget (m of team distance) '
                                                   'or mission.budget_time (s of sim time), or both')
    if m.budget_time is not None and m.budget_time > world.time_limit:
        raise ScenarioError(src, "mission.budget_time", f"{m.budget_time} s exceeds world.time_limit "
                                                        f"({world.time_limit} s), which would end the mission first")


def check_policy(m: MissionCfg, table: Any, src: str) -> tuple[tuple[str, Any], ...]:
    """``mission.policy`` names a policy of the registry (runtime/policies.py: a plug-in is imported here, so
    a broken one is refused before anything starts), and the ``[policy]`` table sets only that policy's
    own parameters, each of its default's type. Returns them with the defaults filled in."""
    if not isinstance(table, dict):
        raise ScenarioError(src, "policy", f"expected a table of the policy's parameters, got {table!r}"[:200])
    try:
        spec = policies.get(m.policy)
    except policies.PolicyError as exc:
        raise ScenarioError(src, "mission.policy", str(exc)) from None
    try:
        return tuple(policies.check_params(spec, table).items())
    except policies.PolicyError as exc:
        key, _, what = str(exc).partition(": ")
        raise ScenarioError(src, key, what) from None


def set_policy_param(raw: dict, key: str, value: Any, src: str) -> bool:
    """``--set policy.KEY=VALUE``: set the policy's own parameter in the raw ``[policy]`` table (checked with
    the rest by ``check_policy``). Returns whether ``key`` was one."""
    if not key.startswith("policy.") or key.count(".") != 1:
        return False
    table = raw.setdefault("policy", {})
    if not isinstance(table, dict):
        raise ScenarioError(src, "policy", f"expected a table of the policy's parameters, got {table!r}"[:200])
    table[key.split(".", 1)[1]] = value
    return True


def unique(src: str, field: str, ids: list[int]) -> None:
    seen: set[int] = set()
    for i, x in enumerate(ids):
        if x in seen:
            raise ScenarioError(src, f"{field}[{i}].id", f"duplicate id {x}")
        seen.add(x)


def check_map(obstacles: tuple[Obstacle, ...], targets: tuple[Target, ...], world: WorldCfg, src: str) -> None:
    w, h = world.size
    polys = [(f"obstacles[{i}]", geo.as_poly(o.polygon)) for i, o in enumerate(obstacles)]
    polys += [(f"targets[{i}]", geo.as_poly(t.polygon)) for i, t in enumerate(targets)]
    for name, p in polys:
        if p[:, 0].min() < 0 or p[:, 1].min() < 0 or p[:, 0].max() > w or p[:, 1].max() > h:
            raise ScenarioError(src, f"{name}.polygon", f"lies outside the workspace [0, {w}] × [0, {h}]")
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            if geo.convex_overlap(polys[i][1], polys[j][1]):
                a, b = polys[i][0], polys[j][0]
                what = "target inside or overlapping an obstacle" if a.startswith("obst") and b.startswith("targ") \
                    else "overlaps"
                raise ScenarioError(src, f"{b}.polygon", f"{what} {a}")


def _free(pt: np.ndarray, r: float, obstacles: tuple[Obstacle, ...], targets: tuple[Target, ...],
          others: list[np.ndarray], world: WorldCfg) -> bool:
    w, h = world.size
    if not (r <= pt[0] <= w - r and r <= pt[1] <= h - r):
        return False
    for o in obstacles:
        if geo.point_polygon_distance(geo.as_poly(o.polygon), pt[None])[0] < r:
            return False
    for t in targets:
        if t.grounded and geo.point_polygon_distance(geo.as_poly(t.polygon), pt[None])[0] < r:
            return False
    return all(np.hypot(*(pt - q)) >= 2 * r for q in others)


def resolve_starts(robots: RobotsCfg, obstacles: tuple[Obstacle, ...], targets: tuple[Target, ...],
                    world: WorldCfg, src: str, seed: int) -> tuple[tuple[float, float, float], ...]:
    if isinstance(robots.starts, str):
        if robots.starts != "random":
            raise ScenarioError(src, "robots.starts", "expected \"random\" or a list of [x, y, θ]")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
        out: list[np.ndarray] = []
        poses = []
        clear = robots.radius + robots.start_clearance
        for i in range(robots.count):
            for _ in range(10_000):
                pt = rng.uniform([0, 0], world.size)
                if _free(pt, clear, obstacles, targets, out, world):
                    break
            else:
                raise ScenarioError(src, "robots.starts", f"no free start pose for robot {i} with clearance {clear} m")
            out.append(pt)
            poses.append((float(pt[0]), float(pt[1]), float(rng.uniform(-math.pi, math.pi))))
        return tuple(poses)
    starts = tuple(robots.starts)
    if len(starts) < robots.count:
        raise ScenarioError(src, "robots.starts", f"{len(starts)} start poses for {robots.count} robots")
    placed: list[np.ndarray] = []
    for i, s in enumerate(starts[: robots.count]):
        pt = np.array(s[:2])
        if not _free(pt, robots.radius, obstacles, targets, placed, world):
            raise ScenarioError(src, f"robots.starts[{i}]", f"robot {i} starts in collision at ({s[0]}, {s[1]})")
        placed.append(pt)
    return tuple((float(s[0]), float(s[1]), float(s[2])) for s in starts[: robots.count])


def name_or_index(x: Any, names: Any, src: str, field: str, what: str) -> int | None:
    """A class or condition given by name or index (None stays None)."""
    if x is None:
        return None
    if isinstance(x, str):
        if x not in names:
            raise ScenarioError(src, field, f"expected one of {list(names)}, got {x!r}")
        return list(names).index(x)
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < len(names):
        raise ScenarioError(src, field, f"expected a {what} name of {list(names)} or an index < {len(names)}")
    return x


def parse_target_prior(t: dict, src: str, path: str, sm: SensorModelCfg) -> dict[str, Any]:
    """A target's prior knowledge: ``prior`` (a class distribution), ``condition`` (λ by name or index:
    known a priori unless ``condition_known = false``) and ``survey`` (wide readings z, normally drawn)."""
    out: dict[str, Any] = {}
    if t.get("prior") is not None:
        p = coerce(list[float], t["prior"], src, f"{path}.prior")
        if len(p) != len(sm.classes) or min(p) < 0 or not math.isclose(sum(p), 1.0, abs_tol=1e-6):
            raise ScenarioError(src, f"{path}.prior", f"expected {len(sm.classes)} probabilities ≥ 0 summing to 1 "
                                                      f"(one per class of {list(sm.classes)}), got {list(p)}")
        out["prior"] = p
    cond = name_or_index(t.get("condition"), sm.conditions, src, f"{path}.condition", "condition")
    if cond is not None:
        out["condition"] = cond
        out["condition_known"] = True
    if "condition_known" in t:
        out["condition_known"] = coerce(bool, t["condition_known"], src, f"{path}.condition_known")
        if out["condition_known"] and cond is None:
            raise ScenarioError(src, f"{path}.condition_known", "true needs the target's condition")
    if t.get("survey") is not None:
        zs = coerce(list[int], t["survey"], src, f"{path}.survey")
        n_z = np.asarray(sm.wide).shape[-1]
        if any(not 0 <= z < n_z for z in zs):
            raise ScenarioError(src, f"{path}.survey", f"expected wide readings z in 0…{n_z - 1}, got {list(zs)}")
        out["survey"] = zs
    return out


def resolve_prior_knowledge(targets: tuple[Target, ...], prior: PriorCfg, sm: SensorModelCfg, seed: int,
                             public: bool) -> tuple[Target, ...]:
    """λ of every target (drawn from the seed where not given), which λ are known, and the survey's
    readings (drawn where ``prior.survey_passes`` asks and the file does not list them): runtime/prior.py."""
    from hysense.runtime import prior as pk

    if public:
        return targets
    wide = np.asarray(sm.wide, dtype=float)
    out = []
    for t in targets:
        cond = t.condition if t.condition is not None else pk.draw_condition(sm.condition_prior, seed, t.id)
        known = t.condition_known or prior.conditions == "known"
        survey = t.survey
        if survey is None and prior.survey_passes is not None:
            assert t.true_class is not None  # the full scenario's classes are drawn before its prior knowledge
            survey = pk.draw_survey(wide, int(t.true_class), cond, prior.survey_passes, seed, t.id)
        out.append(dataclasses.replace(t, condition=cond, condition_known=known, survey=survey))
    return tuple(out)

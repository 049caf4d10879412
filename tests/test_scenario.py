"""Scenario files (runtime/scenario.py): bad input refused with the field named, docs/SCENARIO.md
complete, and the paper scenario sensible (every target reachable and measurable)."""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from collections import deque

import numpy as np
import pytest

from hysense.runtime import fov as fovmod
from hysense.runtime import geometry as geo
from hysense.runtime.scenario import ScenarioError, build_scenario, load_scenario, read_raw, valid_keys
from hysense.world.sensors import Geometry
from tests.helpers import REPO

PAPER = REPO / "scenarios" / "paper.toml"
RAW = read_raw(PAPER)


def refused(mutate, seed: int | None = None) -> ScenarioError:
    raw = copy.deepcopy(RAW)
    mutate(raw)
    with pytest.raises(ScenarioError) as e:
        build_scenario(raw, "x.toml", seed)
    assert str(e.value).startswith("x.toml: ")
    return e.value


def test_the_paper_scenario_loads_for_many_seeds():
    for seed in range(6):
        sc = load_scenario(PAPER, seed=seed)
        assert len(sc.obstacles) == 11 and len(sc.targets) == 12 and len(sc.starts) == sc.robots.count
        assert all(t.true_class is not None for t in sc.targets)


# ------------------------------------------------------------------ bad input, field by field

def test_overlapping_obstacles_are_refused():
    def m(raw):
        raw["obstacles"][1]["polygon"] = [[12, 9], [16, 9], [16, 12], [12, 12]]  # into obstacle 0
    e = refused(m)
    assert e.field == "obstacles[1].polygon" and "overlaps obstacles[0]" in e.expected


def test_a_target_inside_an_obstacle_is_refused():
    def m(raw):
        raw["targets"][0]["polygon"] = [[9, 9], [10, 9], [10, 10], [9, 10]]  # inside obstacle 0
    e = refused(m)
    assert e.field == "targets[0].polygon" and "obstacle" in e.expected


def test_overlapping_targets_are_refused():
    def m(raw):
        raw["targets"][1]["polygon"] = raw["targets"][0]["polygon"]
    assert refused(m).field == "targets[1].polygon"


@pytest.mark.parametrize("starts, field", [
    ([[10.0, 9.0, 0.0], [30.0, 30.0, 0.0], [40.0, 5.0, 0.0]], "robots.starts[0]"),  # inside obstacle 0
    ([[3.0, 25.0, 0.0], [3.2, 25.0, 0.0], [40.0, 5.0, 0.0]], "robots.starts[1]"),  # on robot 0
    ([[3.0, 25.0, 0.0], [4.0, 3.5, 0.0], [40.0, 5.0, 0.0]], "robots.starts[1]"),  # on grounded target 0
    ([[3.0, 25.0, 0.0], [25.0, 25.0, 0.0], [0.1, 5.0, 0.0]], "robots.starts[2]"),  # through the boundary
    ([[3.0, 25.0, 0.0], [25.0, 25.0, 0.0]], "robots.starts"),  # fewer poses than robots
])
def test_robots_starting_in_collision_are_refused(starts, field):
    def m(raw):
        raw["robots"]["starts"] = starts
    assert refused(m).field == field


def test_a_robot_may_start_under_an_airborne_target():
    raw = copy.deepcopy(RAW)
    raw["robots"]["starts"] = [[16.0, 15.0, 0.0], [25.0, 25.0, 0.0], [40.0, 5.0, 0.0]]  # under target 1
    sc = build_scenario(raw, "x.toml")
    assert sc.starts[0] == (16.0, 15.0, 0.0)


@pytest.mark.parametrize("poly, why", [
    ([[2, 2], [6, 2], [4, 3], [6, 6], [2, 6]], "not convex"),
    ([[2, 2], [4, 4], [6, 6]], "degenerate"),
    ([[2, 2], [6, 6], [6, 3], [2, 6]], "not convex"),  # a bow tie
    ([[7.0, 5.0], [3.382, 6.176], [5.618, 3.098], [5.618, 6.902], [3.382, 3.824]], "self-intersecting"),  # ★
    ([[2, 2], [3, 3]], "at least 3 vertices"),
    ([[2, 2], [2, 2], [3, 2], [3, 3]], "repeated vertex"),
    ([[2, 2], [4, 2], [4, "x"]], "pairs"),
])
def test_bad_polygons_are_refused(poly, why):
    def m(raw):
        raw["obstacles"][0]["polygon"] = poly
    e = refused(m)
    assert e.field == "obstacles[0].polygon" and why in e.expected


def test_a_polygon_outside_the_workspace_is_refused():
    def m(raw):
        raw["targets"][11]["polygon"] = [[49, 49], [51, 49], [51, 51], [49, 51]]
    e = refused(m)
    assert e.field == "targets[11].polygon" and "outside the workspace" in e.expected


@pytest.mark.parametrize("where, value, field", [
    ("accurate", None, "sensor_model.accurate[0][1]"),
    ("wide", None, "sensor_model.wide[1][2]"),
    ("prior", [0.5, 0.3, 0.3], "sensor_model.prior"),
    ("condition_prior", [0.7, 0.2], "sensor_model.condition_prior"),
    ("prior", [0.5, 0.5], "sensor_model.prior"),  # wrong length
])
def test_probability_tables_that_do_not_sum_to_one_are_refused(where, value, field):
    def m(raw):
        sm = raw["sensor_model"]
        if where == "accurate":
            sm["accurate"][0][1] = [0.03, 0.90, 0.17]
        elif where == "wide":
            sm["wide"][1][2] = [0.275, 0.275, 0.40]
        else:
            sm[where] = value
    e = refused(m)
    assert e.field == field


def test_negative_probabilities_and_wrong_table_shapes_are_refused():
    def neg(raw):
        raw["sensor_model"]["accurate"][0][0] = [1.1, -0.05, -0.05]
    assert refused(neg).field == "sensor_model.accurate"

    def shape(raw):
        raw["sensor_model"]["wide"] = raw["sensor_model"]["wide"][:1]
    e = refused(shape)
    assert e.field == "sensor_model.wide" and "shape" in e.expected


def test_a_goal_larger_than_the_number_of_targets_is_refused():
    def m(raw):
        raw["coordinator"]["goal"] = 13
    e = refused(m)
    assert e.field == "coordinator.goal" and "12 targets" in e.expected


@pytest.mark.parametrize("mutate, field", [
    (lambda r: r["world"].__setitem__("dt", -0.1), "world.dt"),
    (lambda r: r["world"].__setitem__("sise", [1, 2]), "world.sise"),
    (lambda r: r.__setitem__("wrold", {}), "wrold"),
    (lambda r: r["robots"].__setitem__("count", "three"), "robots.count"),
    (lambda r: r["sensors"]["accurate"].__setitem__("half_angle", 1.7), "sensors.accurate.half_angle"),
    (lambda r: r["targets"][2].__setitem__("z_range", [3.0, 1.0]), "targets[2].z_range"),
    (lambda r: r["targets"][2].__setitem__("class", "tank"), "targets[2].class"),
    (lambda r: r["targets"][2].__setitem__("id", 1), "targets[2].id"),
    (lambda r: r["prior"].__setitem__("targets", [0, 99]), "prior.targets"),
    (lambda r: r["coordinator"].__setitem__("tau", 1.0), "coordinator.tau"),
    (lambda r: r["mission"].__setitem__("policy", "greedy"), "mission.policy"),
])
def test_other_bad_fields_are_refused_by_name(mutate, field):
    assert refused(mutate).field == field


def test_bad_overrides_are_refused():
    with pytest.raises(ScenarioError) as e:
        load_scenario(PAPER, overrides=["planner.nope=1"])
    assert e.value.field == "planner.nope"
    with pytest.raises(ScenarioError) as e:
        load_scenario(PAPER, overrides=["robots.v_max=-1"])
    assert e.value.field == "robots.v_max"


# ------------------------------------------------------------------ docs/SCENARIO.md

def doc_tables() -> dict[str, str]:
    """``section.key`` → the default cell, for every row of a ``## [section]`` table in the doc."""
    out: dict[str, str] = {}
    section = None
    for line in (REPO / "docs" / "SCENARIO.md").read_text().splitlines():
        h = re.match(r"^## \[(\[)?([a-z_.]+)\]", line)
        if h:
            section = None if h.group(1) else h.group(2)  # [[obstacles]] and [[targets]] are not --set keys
            continue
        if line.startswith("## "):
            section = None
            continue
        row = re.match(r"^\| `([a-z_0-9]+)` \|[^|]*\| (.*?) \| ", line)
        if section and row:
            out[f"{section}.{row.group(1)}"] = row.group(2)
    return out


def test_the_doc_lists_every_key_and_no_other():
    doc = set(doc_tables())
    code = set(valid_keys())
    assert not code - doc, f"keys missing from docs/SCENARIO.md: {sorted(code - doc)}"
    assert not doc - code, f"keys in docs/SCENARIO.md that the code does not accept: {sorted(doc - code)}"


def test_the_doc_defaults_are_the_code_defaults():
    from hysense.runtime import scenario as S

    classes = dict(S._SECTIONS)  # noqa: SLF001 - the schema itself
    checked = 0
    for key, cell in doc_tables().items():
        lit = re.fullmatch(r"`(.+)`", cell.strip())
        section, name = key.rsplit(".", 1)
        default = next(f.default for f in dataclasses.fields(classes[section]) if f.name == name)
        if cell.strip().startswith("none"):  # documented as absent: the code's default is None
            assert default is None, key
            checked += 1
            continue
        if not lit:
            continue
        value = tomllib.loads(f"x = {lit.group(1)}")["x"]
        plain = json_like(default)
        assert value == pytest.approx(plain) if isinstance(plain, float) else value == plain, key
        checked += 1
    assert checked >= len(valid_keys()) - 2


def json_like(x):
    if isinstance(x, (tuple, list)):
        return [json_like(v) for v in x]
    return x


# ------------------------------------------------------------------ the paper scenario is sensible

def free_grid(sc, res: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells where a robot's centre fits (clear of obstacles, grounded targets and the walls)."""
    w, h = sc.world.size
    xs = np.arange(res / 2, w, res)
    ys = np.arange(res / 2, h, res)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    r = sc.robots.radius + 0.05
    free = (pts[:, 0] >= r) & (pts[:, 0] <= w - r) & (pts[:, 1] >= r) & (pts[:, 1] <= h - r)
    for poly in [o.polygon for o in sc.obstacles] + [t.polygon for t in sc.targets if t.grounded]:
        free &= geo.point_polygon_distance(geo.as_poly(poly), pts) >= r
    return free.reshape(X.shape), xs, ys


def reachable(free: np.ndarray, seeds: list[tuple[int, int]]) -> np.ndarray:
    seen = np.zeros_like(free)
    q = deque(s for s in seeds if free[s])
    for s in q:
        seen[s] = True
    while q:
        i, j = q.popleft()
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                q.append((a, b))
    return seen


def test_every_paper_target_is_measurable_from_a_reachable_pose():
    sc = load_scenario(PAPER, seed=0)
    free, xs, ys = free_grid(sc)
    res = xs[1] - xs[0]
    cell = lambda x, y: (int(x / res), int(y / res))  # noqa: E731
    reach = reachable(free, [cell(*s[:2]) for s in sc.starts])
    assert reach.sum() > 0.5 * free.sum()  # one connected workspace, not islands
    g = Geometry(sc)
    for ti, t in enumerate(sc.targets):
        rf = fovmod.reduced_fov(sc.accurate, t.z_range)
        assert not rf.empty, f"target {t.id}: its band {t.z_range} is out of the cone's reach"
        c = geo.centroid(geo.as_poly(t.polygon))
        poses = []
        for d in np.linspace(max(rf.r_near, 0.5), rf.r_far, 8):
            for phi in np.linspace(-math.pi, math.pi, 24, endpoint=False):
                x, y = c[0] + d * math.cos(phi), c[1] + d * math.sin(phi)
                if 0 < x < sc.world.size[0] and 0 < y < sc.world.size[1] and reach[cell(x, y)]:
                    poses.append((x, y, phi + math.pi))  # facing the target
        assert poses, f"target {t.id}: no reachable pose at measuring distance"
        out = g.sense(np.array(poses), np.arange(len(poses)))
        obj = len(sc.obstacles) + ti  # the world's object index of target ti
        assert any(obj in m.tolist() for m in out.measurable), f"target {t.id} cannot be measured from any " \
                                                                "reachable pose"

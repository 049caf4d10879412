"""Map generation (runtime/mapgen.py) and the ``[generate]`` section of a scenario."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hysense.runtime import geometry as geo
from hysense.runtime.mapgen import generate_map
from hysense.runtime.scenario import ScenarioError, load_scenario
from hysense.runtime.sections import GenerateCfg
from tests.helpers import REPO


@pytest.mark.parametrize("seed", range(5))
def test_generated_maps_are_convex_apart_and_inside(seed):
    gen = GenerateCfg(obstacles=15, targets=14, airborne=0.4, clearance=2.0)
    size = (60.0, 50.0)
    obstacles, targets = generate_map(gen, size, np.random.default_rng(seed))
    assert [o.id for o in obstacles] == list(range(15)) and [t.id for t in targets] == list(range(14))
    polys = [geo.as_poly(o.polygon) for o in obstacles] + [geo.as_poly(t.polygon) for t in targets]
    for p in polys:
        assert geo.polygon_problem(p) is None  # convex, not degenerate
        assert p[:, 0].min() >= gen.clearance - 1e-9 and p[:, 1].min() >= gen.clearance - 1e-9
        assert p[:, 0].max() <= size[0] - gen.clearance + 1e-9 and p[:, 1].max() <= size[1] - gen.clearance + 1e-9
    for a, b in itertools.combinations(polys, 2):
        assert geo.polygon_distance(a, b) >= gen.clearance - 1e-9
    for o, p in zip(obstacles, polys, strict=False):
        r = np.hypot(*(p - p.mean(axis=0)).T).max()
        assert r <= 2 * gen.obstacle_size[1]
        assert 4 <= len(o.polygon) <= 7
    air = [t for t in targets if not t.grounded]
    assert len(air) == round(0.4 * 14)
    assert all(t.z_range == gen.airborne_z for t in air)
    assert all(t.z_range == gen.grounded_z for t in targets if t.grounded)
    assert all(t.true_class is None for t in targets)  # classes are drawn by the scenario, from the prior


def test_same_rng_same_map_other_rng_other_map():
    gen = GenerateCfg()
    a = generate_map(gen, (50.0, 50.0), np.random.default_rng(7))
    b = generate_map(gen, (50.0, 50.0), np.random.default_rng(7))
    c = generate_map(gen, (50.0, 50.0), np.random.default_rng(8))
    assert a == b and a != c


def test_a_map_that_cannot_be_packed_is_refused_naming_generate():
    with pytest.raises(ScenarioError) as e:
        generate_map(GenerateCfg(obstacles=200, clearance=2.5), (40.0, 40.0), np.random.default_rng(0))
    assert e.value.field == "generate.obstacles" and "cannot pack" in e.value.expected
    with pytest.raises(ScenarioError) as e:
        generate_map(GenerateCfg(obstacle_size=(2.0, 30.0)), (40.0, 40.0), np.random.default_rng(0))
    assert e.value.field.startswith("generate.obstacle")
    with pytest.raises(ScenarioError) as e:
        generate_map(GenerateCfg(airborne=1.5), (40.0, 40.0), np.random.default_rng(0))
    assert e.value.field == "generate.airborne"
    with pytest.raises(ScenarioError) as e:
        generate_map(GenerateCfg(target_size=(1.0, 0.5)), (40.0, 40.0), np.random.default_rng(0))
    assert e.value.field == "generate.target_size"


def test_a_large_map_packs():
    obstacles, targets = generate_map(GenerateCfg(obstacles=700, targets=760), (400.0, 400.0),
                                      np.random.default_rng(1))
    assert len(obstacles) == 700 and len(targets) == 760


def test_generated_scenario_file(tmp_path):
    path = REPO / "scenarios" / "generated.toml"
    a = load_scenario(path, seed=1)
    b = load_scenario(path, seed=1)
    c = load_scenario(path, seed=2)
    assert a == b and a.obstacles != c.obstacles
    assert a.generate is not None and len(a.obstacles) == a.generate.obstacles
    assert all(t.true_class is not None for t in a.targets)
    assert len(a.starts) == a.robots.count
    # the resolved scenario (JSON written by the launcher) reads back to the same map
    a.write_json(tmp_path / "s.json")
    back = load_scenario(tmp_path / "s.json")
    assert back.obstacles == a.obstacles and back.targets == a.targets and back.starts == a.starts
    bad = tmp_path / "bad.toml"
    bad.write_text('[world]\nsize = [20.0, 20.0]\n[generate]\nobstacles = 60\n')
    with pytest.raises(ScenarioError) as e:
        load_scenario(bad)
    assert e.value.source == str(bad) and e.value.field == "generate.obstacles"

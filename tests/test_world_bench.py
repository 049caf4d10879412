"""bench/bench_world.py stays runnable: its generated crowd is valid and a tiny run reports its keys
(no speed is asserted here; the figures come from ``python -m hysense.bench.bench_world --json``)."""

from __future__ import annotations

import numpy as np

from hysense.bench.bench_world import make_scenario, raw_rays, run_world
from hysense.runtime import geometry as geo


def test_bench_scenario_has_free_starts_and_the_paper_density():
    sc = make_scenario(30, 8, seed=3)
    assert len(sc.starts) == 30 and sc.wide.rays == 8
    side = sc.world.size[0]
    assert abs(side * side - 30 * 400.0) < 1e-6  # 400 m² per robot
    assert len(sc.obstacles) == round(11 * side * side / 2500) and len(sc.targets) == round(12 * side * side / 2500)
    polys = [geo.as_poly(o.polygon) for o in sc.obstacles] + [geo.as_poly(t.polygon) for t in sc.targets]
    pts = np.array([s[:2] for s in sc.starts])
    for p in polys:
        assert np.all(geo.point_polygon_distance(p, pts) > sc.robots.radius)
    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert np.all(d[np.triu_indices(30, 1)] > 2 * sc.robots.radius)


def test_a_tiny_bench_run_reports_its_figures():
    r = run_world(20, 4, ticks=3, seed=1)
    assert r["robots"] == 20 and r["rays"] == 4 and r["ticks"] == 3
    assert r["rtf"] > 0 and r["world_rays_per_s"] > 0
    assert r["sim"].k == 5 + 3  # warm-up ticks, then the measured ones
    assert raw_rays(r["sim"], n=200) > 0

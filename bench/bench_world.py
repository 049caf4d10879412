"""Benchmark of the world alone (no network): physics + sensing at 10 Hz with both FOVs and targets.

``python -m hysense.bench.bench_world --json`` prints a JSON object with
- ``rtf_100x16``: real-time factor (sim seconds per wall second) of 100 robots × 16 rays;
- ``rtf_1000x8``: the same for 1,000 robots × 8 rays;
- ``world_rays_per_s``: rays of the range fan per wall second of the world's whole sensing pass
  (range fan, wide FOV detection with line of sight, accurate FOV, neighbours, measurements and
  the Observation messages), in the 1,000-robot run;
- ``raw_rays_per_s``: raw pymunk ``segment_query_first`` calls per second on the same space, same run.

The robots wander (random (v, w) commands, redrawn about every 2 s) in a generated map of
400 m² per robot with the paper's density of obstacles and targets (11 and 12 per 2,500 m²).
Targets: rtf_100x16 ≥ 20, rtf_1000x8 ≥ 2 on a 2-core machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pymunk
from scipy.spatial import cKDTree

from hysense.runtime import geometry as geo
from hysense.runtime.mapgen import generate_map
from hysense.runtime.scenario import Scenario, load_scenario
from hysense.runtime.sections import GenerateCfg
from hysense.world.physics import SOLID
from hysense.world.sim import WorldSim

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
AREA_PER_ROBOT = 400.0  # m²


def free_starts(sc: Scenario, n: int, rng: np.random.Generator, clearance: float = 1.0
                ) -> tuple[tuple[float, float, float], ...]:
    """n random poses whose discs stay ``clearance`` away from every object and other start."""
    polys = [geo.as_poly(o.polygon) for o in sc.obstacles] + [geo.as_poly(t.polygon) for t in sc.targets]
    cen = np.array([geo.centroid(p) for p in polys])
    rad = np.array([np.hypot(*(p - c).T).max() for p, c in zip(polys, cen, strict=True)])
    tree = cKDTree(cen)
    w, h = sc.world.size
    r = sc.robots.radius + clearance
    out: list[tuple[float, float, float]] = []
    pts: list[np.ndarray] = []
    while len(out) < n:
        p = rng.uniform([r, r], [w - r, h - r])
        near = tree.query_ball_point(p, r + rad.max())
        if any(np.hypot(*(p - cen[j])) < r + rad[j] for j in near):
            continue
        if pts and np.min(np.hypot(*(np.array(pts) - p).T)) < 2 * r:
            continue
        pts.append(p)
        out.append((float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi))))
    return tuple(out)


def make_scenario(n_robots: int, rays: int, seed: int = 0) -> Scenario:
    """The paper's robots and sensors, n_robots wandering in a generated map sized for them."""
    base = load_scenario(PAPER, seed=seed)
    side = math.sqrt(n_robots * AREA_PER_ROBOT)
    area = side * side / 2500.0
    gen = GenerateCfg(obstacles=int(round(11 * area)), targets=int(round(12 * area)))
    rng = np.random.default_rng(seed)
    obstacles, targets = generate_map(gen, (side, side), rng)
    classes = rng.integers(0, len(base.sensor_model.classes), len(targets))
    targets = tuple(dataclasses.replace(t, true_class=int(c)) for t, c in zip(targets, classes, strict=True))
    sc = dataclasses.replace(
        base, world=dataclasses.replace(base.world, size=(side, side)), obstacles=obstacles, targets=targets,
        robots=dataclasses.replace(base.robots, count=n_robots), wide=dataclasses.replace(base.wide, rays=rays),
        generate=gen, starts=())
    return dataclasses.replace(sc, starts=free_starts(sc, n_robots, rng))


def run_world(n_robots: int, rays: int, ticks: int, seed: int = 0) -> dict:
    sc = make_scenario(n_robots, rays, seed)
    sim = WorldSim(sc)
    rng = np.random.default_rng(seed + 1)
    v = rng.uniform(0.3, 1.0, n_robots)
    w = rng.uniform(-1.0, 1.0, n_robots)
    warm = 5
    t_sense = t_step = 0.0
    rays_cast = 0
    n_obs = n_meas = 0
    for k in range(warm + ticks):
        redraw = rng.random(n_robots) < sim.dt / 2.0
        v = np.where(redraw, rng.uniform(0.3, 1.0, n_robots), v)
        w = np.where(redraw, rng.uniform(-1.0, 1.0, n_robots), w)
        cmds = dict(enumerate(zip(v.tolist(), w.tolist(), strict=True)))
        t0 = time.perf_counter()
        obs = sim.sense()
        t1 = time.perf_counter()
        sim.step(cmds)
        t2 = time.perf_counter()
        if k >= warm:
            t_sense += t1 - t0
            t_step += t2 - t1
            rays_cast += sim.last.rays if sim.last else 0
            n_obs += len(obs)
            n_meas += sum(len(o.measurements) for o in obs)
    wall = t_sense + t_step
    return {"robots": n_robots, "rays": rays, "ticks": ticks, "rtf": ticks * sim.dt / wall,
            "sense_ms_per_tick": 1e3 * t_sense / ticks, "physics_ms_per_tick": 1e3 * t_step / ticks,
            "world_rays_per_s": rays_cast / t_sense, "measurements": n_meas,
            "obstacles": len(sc.obstacles), "targets": len(sc.targets), "side_m": sc.world.size[0],
            "collisions": sum(sim.truth().collisions.values()), "sim": sim}


def raw_rays(sim: WorldSim, n: int = 20000) -> float:
    """Raw pymunk segment_query_first per second, on the world's space, from the robots' poses."""
    space: pymunk.Space = sim.physics.space
    poses = sim.poses()
    R = sim.scenario.wide.range
    angles = sim.geom.angles
    m = len(angles)
    filters = [pymunk.ShapeFilter(group=i + 1, mask=SOLID) for i in range(len(poses))]
    jobs = []
    for q in range(n):
        i = q // m % len(poses)
        x, y, th = poses[i]
        a = th + angles[q % m]
        jobs.append(((float(x), float(y)), (float(x + R * math.cos(a)), float(y + R * math.sin(a))), filters[i]))
    t0 = time.perf_counter()
    for a, b, f in jobs:
        space.segment_query_first(a, b, 0.0, f)
    return n / (time.perf_counter() - t0)


def run(json_out: bool = False, ticks_small: int = 200, ticks_large: int = 60) -> dict:
    small = run_world(100, 16, ticks_small)
    large = run_world(1000, 8, ticks_large)
    raw = raw_rays(large.pop("sim"))
    small.pop("sim")
    result = {
        "rtf_100x16": round(small["rtf"], 2),
        "rtf_1000x8": round(large["rtf"], 2),
        "world_rays_per_s": round(large["world_rays_per_s"]),
        "raw_rays_per_s": round(raw),
        "detail": {"100x16": small, "1000x8": large},
    }
    if json_out:
        print(json.dumps(result, indent=1))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--ticks-small", type=int, default=200)
    ap.add_argument("--ticks-large", type=int, default=60)
    a = ap.parse_args()
    r = run(json_out=a.json, ticks_small=a.ticks_small, ticks_large=a.ticks_large)
    if not a.json:
        for k in ("rtf_100x16", "rtf_1000x8", "world_rays_per_s", "raw_rays_per_s"):
            print(f"{k}: {r[k]}")


if __name__ == "__main__":
    main()

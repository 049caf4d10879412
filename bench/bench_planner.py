"""``python -m hysense.bench.bench_planner [--json] [-n N]``: the time of one tree update of the agent's planner.

The paper scenario's defaults: the known map of scenarios/paper.toml (every obstacle and grounded
target, inflated), one robot mid-run in EXPLOIT with two assigned targets (one grounded, one airborne,
so both reduced FOVs and both detour fields are in play), moving at 0.7 m/s. One update = sample
``planner.samples`` milestones ((12)–(15)), forward-simulate all of them at once ((4) under
(20)–(22)), check the paths against the known map, order the feasible ones by (17) and pick the best
(``agents.tree.expand``). Poses are drawn anew for every update (free of the known map), so the
figure covers open ground and cluttered spots alike. The detour fields are built once per map version
(cached, as in the agent): their one-off cost is reported apart as ``detour_build_ms``.

``--mode explore`` times EXPLORE instead, ordered by (16); ``--mode frontier`` EXPLORE under
``planner.explore = "frontier"`` (agents/frontier.py) with a coverage grid whose left half is seen and
two other robots' goals claiming part of the rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.agents import automaton as am  # noqa: E402
from hysense.agents import frontier as fr  # noqa: E402
from hysense.agents.control import Gains, Limits  # noqa: E402
from hysense.agents.known_map import KnownMap  # noqa: E402
from hysense.agents.tree import expand  # noqa: E402
from hysense.runtime import coverage as cov  # noqa: E402
from hysense.runtime import geometry as geo  # noqa: E402
from hysense.runtime.scenario import load_scenario  # noqa: E402

SCAN_RAYS = 16


def _ray_ranges(km: KnownMap, pose: tuple[float, float, float], angles: np.ndarray, reach: float) -> np.ndarray:
    """The range fan as the world would give it, from the known map (pymunk segment queries)."""
    out = np.empty(len(angles))
    x, y, th = pose
    import pymunk

    f = pymunk.ShapeFilter()
    for i, a in enumerate(angles):
        end = (x + reach * math.cos(th + a), y + reach * math.sin(th + a))
        hit = km.space.segment_query_first((x, y), end, 0.0, f)
        out[i] = reach if hit is None else max(0.0, hit.alpha * reach - km.margin)
    return out


def run(json_out: bool = False, n: int = 300, seed: int = 0, mode: str = "exploit") -> dict:
    sc = load_scenario(REPO / "scenarios" / "paper.toml")
    pl = sc.planner
    if mode == "frontier":
        pl = dataclasses.replace(pl, explore="frontier")
    km = KnownMap(sc.world.size, sc.robots.radius, margin=pl.margin)
    km.add_many(((o.id, o.polygon) for o in sc.obstacles), ((t.id, t.polygon, t.z_range) for t in sc.targets))
    rng = np.random.default_rng(seed)
    ctx = am.Context(planner=pl, accurate=sc.accurate, gains=Gains.from_cfg(pl), limits=Limits.from_robots(sc.robots),
                     dt=sc.world.dt, radius=sc.robots.radius, km=km, rng=np.random.default_rng(seed + 1),
                     wide=(sc.wide.range, sc.wide.fov))
    by_id = {t.id: t for t in sc.targets}
    assigned = [am.TargetView(t.id, geo.as_poly(t.polygon), t.z_range, v)
                for t, v in ((by_id[6], 0.9), (by_id[9], 0.6))]  # grounded at (24, 28), airborne at (22, 34)
    angles = np.linspace(-sc.wide.fov / 2, sc.wide.fov / 2, SCAN_RAYS)
    state = am.AgentState(mode=am.EXPLOIT, assigned=(6, 9))
    coverage = None
    if mode != "exploit":
        state, assigned = am.AgentState(mode=am.EXPLORE), []
        spec = cov.GridSpec(sc.world.size, sc.coordinator.coverage_cell)
        seen = spec.empty()
        seen[: spec.nx // 2] = True
        coverage = fr.CoverageView(spec, seen, {1: (40.0, 10.0), 2: (35.0, 40.0)}, 1)
    t0 = time.perf_counter()
    for tv in assigned:
        ctx.detours.get(km, ("t", tv.id), tv.polygon, reach=1.0)
    detour_ms = 1e3 * (time.perf_counter() - t0)
    gains, lim = ctx.gains, ctx.limits
    times: list[float] = []
    feasible: list[int] = []
    while len(times) < n:
        xy = rng.uniform(1.0, 49.0, 2)
        if km.clearance(xy) < 0.2:
            continue
        pose = (float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
        vel = (0.7, float(rng.uniform(-0.3, 0.3)))
        ranges = _ray_ranges(km, pose, angles, sc.wide.range)
        inputs = am.Inputs(t=0.0, pose=pose, vel=vel, scan_angles=angles, scan_ranges=ranges, assigned=assigned,
                           coverage=coverage)
        value_fn = am._value_fn(state, inputs, ctx)  # noqa: SLF001 - the agent's own ordering (17)
        t1 = time.perf_counter()
        exp = expand(pose, vel, angles, ranges, km, value_fn, ctx.rng, cfg=pl, gains=gains, lim=lim)
        times.append(time.perf_counter() - t1)
        feasible.append(int(exp.feasible.sum()))
    ms = np.asarray(times) * 1e3
    result = {
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "mean_ms": round(float(ms.mean()), 3),
        "updates": n,
        "samples_per_update": pl.samples,
        "feasible_mean": round(float(np.mean(feasible)), 2),
        "no_feasible_frac": round(float(np.mean(np.asarray(feasible) == 0)), 3),
        "detour_build_ms": round(detour_ms, 1),
        "target_p50_ms": 5.0,
        "mode": mode,
    }
    if json_out:
        print(json.dumps(result, indent=1))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("-n", type=int, default=300, help="tree updates to time")
    ap.add_argument("--mode", choices=("exploit", "explore", "frontier"), default="exploit",
                    help="EXPLOIT by (17) (default), EXPLORE by (16), or EXPLORE by the frontier value")
    a = ap.parse_args()
    r = run(json_out=a.json, n=a.n, mode=a.mode)
    if not a.json:
        for k in ("p50_ms", "p99_ms", "feasible_mean", "detour_build_ms"):
            print(f"{k}: {r[k]}")


if __name__ == "__main__":
    main()

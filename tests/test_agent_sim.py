"""Offline closed loop for the agent tests: the agent's automaton, a simple kinematic integrator with a
first-order velocity lag, and an exact ray-cast range fan against the map (no processes, no pymunk).

Owned by the agents engineer (used by tests/test_agent_*.py only)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hysense.agents import automaton as am
from hysense.agents.control import Gains, Limits, arc_step, track
from hysense.agents.known_map import KnownMap
from hysense.agents.potential import Neighbour
from hysense.runtime import geometry as geo
from hysense.runtime.sections import AccurateCfg, PlannerCfg


def ray_cast(origin: np.ndarray, angles: np.ndarray, polys: list[np.ndarray], size: tuple[float, float],
             max_range: float) -> np.ndarray:
    """Distance along each world angle from ``origin`` to the first polygon edge or boundary."""
    w, h = size
    segs = [np.array([[0, 0], [w, 0]]), np.array([[w, 0], [w, h]]), np.array([[w, h], [0, h]]),
            np.array([[0, h], [0, 0]])]
    for p in polys:
        for i in range(len(p)):
            segs.append(np.array([p[i], p[(i + 1) % len(p)]]))
    s = np.asarray(segs, dtype=float)  # (E, 2, 2)
    a = s[:, 0]
    e = s[:, 1] - s[:, 0]
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (R, 2)
    ao = a[None] - origin[None, None]  # (1, E, 2)
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (R, E)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[..., 0] * e[None, :, 1] - ao[..., 1] * e[None, :, 0]) / den
        u = (ao[..., 0] * d[:, None, 1] - ao[..., 1] * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf)
    return np.minimum(t.min(axis=1), max_range)


@dataclasses.dataclass
class Bot:
    pose: np.ndarray
    vel: np.ndarray
    state: am.AgentState
    ctx: am.Context
    travelled: float = 0.0
    t: float = 0.0  # sim time, across calls of run()
    collided: bool = False
    min_clear: float = math.inf


def make_bot(pose: tuple[float, float, float], size: tuple[float, float], polys: list[np.ndarray],
             planner: PlannerCfg | None = None, seed: int = 0, radius: float = 0.3, dt: float = 0.1,
             policy: str = "info", known: bool = True) -> Bot:
    pl = planner or PlannerCfg()
    km = KnownMap(size, radius, margin=pl.margin)
    if known:
        for i, p in enumerate(polys):
            km.add_obstacle(i, p)
    lim = Limits(v_max=1.0, w_max=1.5, a_max=1.0, alpha_max=4.0, tau=0.2)
    ctx = am.Context(planner=pl, accurate=AccurateCfg(), gains=Gains.from_cfg(pl), limits=lim, dt=dt,
                     radius=radius, km=km, rng=np.random.default_rng(seed), policy=policy)
    return Bot(np.array(pose, dtype=float), np.zeros(2), am.AgentState(), ctx)


SCAN = np.linspace(-math.pi / 2, math.pi / 2, 16)


def run(bots: list[Bot], polys: list[np.ndarray], size: tuple[float, float], ticks: int, dt: float = 0.1,
        assigned: dict[int, list[am.TargetView]] | None = None, stop_at: tuple[float, float, float] | None = None,
        sensor_range: float = 10.0) -> int:
    """Run the closed loop; returns the number of ticks run. ``stop_at`` = (x, y, r): stop once bot 0
    is within r of (x, y). Every bot records its distance, the smallest true clearance to the map and
    whether it ever touched an obstacle, a boundary or another bot."""
    assigned = assigned or {}
    radius = bots[0].ctx.radius
    for k in range(ticks):
        decisions = []
        for i, b in enumerate(bots):
            ranges = ray_cast(b.pose[:2], b.pose[2] + SCAN, polys, size, sensor_range)
            nbs = [Neighbour((float(o.pose[0]), float(o.pose[1])), o.state.mode == am.EXPLOIT)
                   for j, o in enumerate(bots) if j != i and np.hypot(*(o.pose[:2] - b.pose[:2])) < sensor_range]
            inp = am.Inputs(t=b.t, pose=tuple(b.pose), vel=tuple(b.vel), scan_angles=SCAN, scan_ranges=ranges,
                            neighbours=nbs, assigned=assigned.get(i, ()))
            b.state, dec = am.step(b.state, inp, b.ctx)
            decisions.append(dec)
        for b, dec in zip(bots, decisions, strict=True):
            lim = b.ctx.limits
            v = float(track(np.float64(b.vel[0]), np.float64(min(dec.v, lim.v_max)), dt, lim.tau, lim.a_max))
            w = float(track(np.float64(b.vel[1]), np.float64(np.clip(dec.w, -lim.w_max, lim.w_max)), dt, lim.tau,
                            lim.alpha_max))
            x, y, th = arc_step(np.float64(b.pose[0]), np.float64(b.pose[1]), np.float64(b.pose[2]), v, w, dt)
            b.travelled += math.hypot(float(x) - b.pose[0], float(y) - b.pose[1])
            b.pose = np.array([float(x), float(y), float(th)])
            b.t += dt
            b.vel = np.array([v, w])
            w_, h_ = size
            c = min(b.pose[0], b.pose[1], w_ - b.pose[0], h_ - b.pose[1])
            for p in polys:
                c = min(c, float(geo.point_polygon_distance(p, b.pose[None, :2])[0]))
            c -= radius
            b.min_clear = min(b.min_clear, c)
            if c < 0:
                b.collided = True
        for i in range(len(bots)):
            for j in range(i + 1, len(bots)):
                if np.hypot(*(bots[i].pose[:2] - bots[j].pose[:2])) < 2 * radius:
                    bots[i].collided = bots[j].collided = True
        if stop_at is not None and np.hypot(bots[0].pose[0] - stop_at[0], bots[0].pose[1] - stop_at[1]) < stop_at[2]:
            return k + 1
    return ticks


def test_ray_cast_hits_the_nearest_edge_or_the_boundary() -> None:
    box = geo.rect(4.0, 2.0, 6.0, 4.0)
    angles = np.array([0.0, math.pi, math.pi / 2, math.atan2(-1.0, 4.0)])
    r = ray_cast(np.array([1.0, 3.0]), angles, [box], (10.0, 10.0), 20.0)
    # ahead: the box's face x = 4; behind: the boundary x = 0; up: the boundary y = 10; toward the
    # box's lower corner (5, 2): the face x = 4 at y = 2.25
    np.testing.assert_allclose(r, [3.0, 1.0, 7.0, math.hypot(3.0, 0.75)])
    assert ray_cast(np.array([1.0, 3.0]), np.array([0.0]), [box], (10.0, 10.0), 2.5)[0] == 2.5

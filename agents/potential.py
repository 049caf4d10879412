"""The repulsive potential field between robots and known obstacles, (5)–(11), and its controls (9)–(10).

(5)  U(q) = ½η1(1/ρ − 1/ρ0)² for ρ ≤ ρ0, else 0;  (6) ∇U = −η1(1/ρ − 1/ρ0)·∇ρ/ρ² (∇ρ points away)
(7)  an explorer sums U over every neighbour within ρ0 and the known obstacles; (11) an exploiter sums
     over the exploiting neighbours only (explorers yield to exploiters) and the known obstacles
(8)  F = −∇U;  (9) w_c turns toward ∠F by the shorter side, (∠F − θ)/Δt saturated at w_max;
(10) v_c = v + k‖F‖, pruned to v_max.

ρ is the distance to the C-obstacle: for another disc robot of the same radius r, the centre distance
less 2r; for a polygon, the distance from the centre to the polygon less r. The known obstacles are
the known map's (``KnownMap.polygons_near``), the workspace boundary's four walls among them: a field
blind to the boundary pushes a robot through it (away from a neighbour between it and the wall).

Three refinements, each documented where the parameter is (PlannerCfg):
- The paper adds the gradient to the controller that tracks the path τ_i; here that tracking term is a
  unit attraction toward the milestone being approached, so the field deflects the robot instead of
  only pushing it back.
- A head-on pair has collinear forces and would stall; the neighbour repulsion gets a tangential share
  ``kappa`` (the away vector turned 90° counter-clockwise: both robots veer to their right), so two
  robots on a head-on course pass each other. kappa = 0 is the paper's field.
- (10) is applied with the force projected on the heading, v_c = v + k‖F‖cos(∠F − θ), clipped to
  [0, v_max]: as written, (10) accelerates even while the robot still faces the neighbour it is
  turning away from.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from hysense.runtime import geometry as geo


def potential(rho: float, eta1: float, rho0: float) -> float:
    """(5)."""
    if rho > rho0:
        return 0.0
    rho = max(rho, 1e-6)
    return 0.5 * eta1 * (1.0 / rho - 1.0 / rho0) ** 2


def repulsion_magnitude(rho: float, eta1: float, rho0: float) -> float:
    """‖∇U‖ of (6): η1(1/ρ − 1/ρ0)/ρ² for ρ ≤ ρ0 (‖∇ρ‖ = 1), else 0."""
    if rho > rho0:
        return 0.0
    rho = max(rho, 1e-3)
    return eta1 * (1.0 / rho - 1.0 / rho0) / (rho * rho)


@dataclasses.dataclass(frozen=True)
class Neighbour:
    xy: tuple[float, float]
    exploiting: bool


def neighbours_in_range(xy: Sequence[float], neighbours: Sequence[Neighbour], radius: float, rho0: float,
                        exploiting: bool, rho_safe: float = 0.0) -> list[Neighbour]:
    """N_r of (7) (an explorer: every neighbour) or N_t of (11) (an exploiter: exploiting ones only),
    with ρ(q, q_j) = centre distance − 2r < ρ0. An explorer closer than ``rho_safe`` counts for an
    exploiter too (a safety net, not in the paper: an explorer that cannot get out of the way in time
    is not run over)."""
    out = []
    for nb in neighbours:
        rho = math.hypot(nb.xy[0] - xy[0], nb.xy[1] - xy[1]) - 2 * radius
        if exploiting and not nb.exploiting and rho >= rho_safe:
            continue
        if rho < rho0:
            out.append(nb)
    return out


def field_force(xy: Sequence[float], neighbours: Sequence[Neighbour], obstacles: Sequence[np.ndarray],
                radius: float, eta1: float, rho0: float, kappa: float = 0.0,
                goal: Sequence[float] | None = None) -> np.ndarray:
    """(8): F = −∇U over the given neighbours (already filtered by (7)/(11)) and known obstacles
    within ρ0, plus the unit tracking attraction toward ``goal`` if given. Returns F (2,)."""
    p = np.asarray(xy, dtype=float)
    f = np.zeros(2)
    for nb in neighbours:
        d = p - np.asarray(nb.xy, dtype=float)
        dist = float(np.hypot(*d))
        rho = dist - 2 * radius
        mag = repulsion_magnitude(rho, eta1, rho0)
        if mag <= 0:
            continue
        away = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
        tangent = np.array([-away[1], away[0]])
        f += mag * (away + kappa * tangent)
    for poly in obstacles:
        near = geo.nearest_point_on_polygon(poly, p)
        d = p - near
        dist = float(np.hypot(*d))
        if dist < 1e-9:  # centre inside the polygon: push out from its centroid
            d = p - geo.centroid(poly)
            dist = float(np.hypot(*d)) or 1.0
            rho = 0.0
        else:
            rho = dist - radius
        mag = repulsion_magnitude(rho, eta1, rho0)
        if mag > 0:
            f += mag * d / dist
    if goal is not None:
        g = np.asarray(goal, dtype=float) - p
        n = float(np.hypot(*g))
        if n > 1e-9:
            f += g / n
    return f


def total_potential(xy: Sequence[float], neighbours: Sequence[Neighbour], obstacles: Sequence[np.ndarray],
                    radius: float, eta1: float, rho0: float) -> float:
    """(7)/(11): Σ U over neighbours and obstacles (for tests and the viewer)."""
    p = np.asarray(xy, dtype=float)
    u = 0.0
    for nb in neighbours:
        u += potential(float(np.hypot(*(p - np.asarray(nb.xy)))) - 2 * radius, eta1, rho0)
    for poly in obstacles:
        u += potential(float(geo.point_polygon_distance(poly, p[None])[0]) - radius, eta1, rho0)
    return u


def field_controls(theta: float, v: float, force: np.ndarray, dt: float, w_max: float, v_max: float,
                   k: float) -> tuple[float, float]:
    """(9)–(10): turn toward ∠F by the shorter side at (∠F − θ)/Δt saturated at w_max; v_c = v +
    k‖F‖cos(∠F − θ) in [0, v_max] (projected, see the module doc)."""
    fn = float(np.hypot(force[0], force[1]))
    if fn < 1e-12:
        return max(0.0, min(v, v_max)), 0.0
    ang = math.atan2(force[1], force[0])
    err = (ang - theta + math.pi) % (2 * math.pi) - math.pi
    w_c = max(-w_max, min(w_max, err / dt))
    v_c = v + k * fn * math.cos(err)
    return max(0.0, min(v_max, v_c)), w_c

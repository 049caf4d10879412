"""Draw a whole map from the seed: the scenario's ``[generate]`` section.

Obstacles and targets are convex polygons inscribed in circles (their circumcircles): an obstacle has
4–7 vertices at random angles on a circle of random radius in ``obstacle_size``, a target is a
rotated square of circumradius in ``target_size``. Objects are placed one after another at uniform
random centres and kept when their circumcircle is at least ``clearance`` from every earlier one's
and from the boundary, which guarantees the polygons themselves are that far apart (a grid over the
workspace keeps each check local, so large maps pack quickly). ``round(airborne · targets)`` of the
targets, chosen at random, get the ``airborne_z`` band, the others ``grounded_z``. Ids run 0.. in
each kind. A map that cannot be packed raises ScenarioError naming ``generate``.
"""

from __future__ import annotations

import math

import numpy as np

from hysense.runtime.scenario import ScenarioError
from hysense.runtime.sections import GenerateCfg, Obstacle, Target

ATTEMPTS = 2000  # random centres tried per object before giving up
MIN_GAP = 0.35  # rad, smallest angle between consecutive vertices of an obstacle


def _convex_on_circle(rng: np.random.Generator, n: int) -> np.ndarray:
    """n sorted angles on the circle, no gap below MIN_GAP and none above π (the centre is inside)."""
    for _ in range(1000):
        a = np.sort(rng.uniform(0, 2 * math.pi, n))
        gaps = np.diff(np.append(a, a[0] + 2 * math.pi))
        if gaps.min() >= MIN_GAP and gaps.max() < math.pi - 1e-6:
            return a
    return np.arange(n) * (2 * math.pi / n) + rng.uniform(0, 2 * math.pi)


class _Grid:
    def __init__(self, size: tuple[float, float], cell: float):
        self.cell = cell
        self.cells: dict[tuple[int, int], list[tuple[float, float, float]]] = {}

    def ok(self, x: float, y: float, r: float, clearance: float, reach: float) -> bool:
        c = self.cell
        i0, i1 = int((x - reach) // c), int((x + reach) // c)
        j0, j1 = int((y - reach) // c), int((y + reach) // c)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for (u, v, s) in self.cells.get((i, j), ()):
                    if math.hypot(x - u, y - v) < r + s + clearance:
                        return False
        return True

    def add(self, x: float, y: float, r: float) -> None:
        self.cells.setdefault((int(x // self.cell), int(y // self.cell)), []).append((x, y, r))


def generate_map(gen: GenerateCfg, size: tuple[float, float], rng: np.random.Generator
                 ) -> tuple[tuple[Obstacle, ...], tuple[Target, ...]]:
    """Obstacles and targets (convex, non-overlapping, ``clearance`` apart and from the boundary)."""
    w, h = float(size[0]), float(size[1])
    for name, lo_hi in (("obstacle_size", gen.obstacle_size), ("target_size", gen.target_size)):
        if not 0 < lo_hi[0] <= lo_hi[1]:
            raise ScenarioError("[generate]", f"generate.{name}", f"expected 0 < min ≤ max in m, got {list(lo_hi)}")
    if gen.obstacles < 0 or gen.targets < 0:
        raise ScenarioError("[generate]", "generate.obstacles", "expected non-negative counts")
    if not 0.0 <= gen.airborne <= 1.0:
        raise ScenarioError("[generate]", "generate.airborne", f"expected a fraction in [0, 1], got {gen.airborne}")
    if gen.clearance < 0:
        raise ScenarioError("[generate]", "generate.clearance", f"expected a length ≥ 0, got {gen.clearance}")
    for name, z in (("grounded_z", gen.grounded_z), ("airborne_z", gen.airborne_z)):
        if not 0 <= z[0] < z[1]:
            raise ScenarioError("[generate]", f"generate.{name}", f"expected 0 ≤ low < high in m, got {list(z)}")
    rmax = max(gen.obstacle_size[1], gen.target_size[1])
    grid = _Grid((w, h), cell=2 * rmax + gen.clearance)
    reach = 2 * rmax + gen.clearance

    def place(r: float, what: str, i: int) -> tuple[float, float]:
        m = r + gen.clearance
        if 2 * m > w or 2 * m > h:
            raise ScenarioError("[generate]", f"generate.{what}_size",
                                f"a {what} of radius {r:.3g} m with clearance {gen.clearance} m does not fit "
                                f"in {w} × {h} m")
        for _ in range(ATTEMPTS):
            x, y = float(rng.uniform(m, w - m)), float(rng.uniform(m, h - m))
            if grid.ok(x, y, r, gen.clearance, reach):
                grid.add(x, y, r)
                return x, y
        raise ScenarioError("[generate]", f"generate.{what}s",
                            f"cannot pack {what} {i} (radius {r:.3g} m, clearance {gen.clearance} m) after "
                            f"{ATTEMPTS} tries in {w} × {h} m: use fewer or smaller objects or a larger world")

    obstacles = []
    for i in range(gen.obstacles):
        r = float(rng.uniform(*gen.obstacle_size))
        n = int(rng.integers(4, 8))
        a = _convex_on_circle(rng, n)
        x, y = place(r, "obstacle", i)
        poly = tuple((x + r * math.cos(t), y + r * math.sin(t)) for t in a)
        obstacles.append(Obstacle(i, poly))
    n_air = int(round(gen.airborne * gen.targets))
    air = set(rng.permutation(gen.targets)[:n_air].tolist()) if gen.targets else set()
    targets = []
    for i in range(gen.targets):
        r = float(rng.uniform(*gen.target_size))
        phase = float(rng.uniform(0, math.pi / 2))
        x, y = place(r, "target", i)
        poly = tuple((x + r * math.cos(phase + k * math.pi / 2), y + r * math.sin(phase + k * math.pi / 2))
                     for k in range(4))
        z = gen.airborne_z if i in air else gen.grounded_z
        targets.append(Target(i, poly, (float(z[0]), float(z[1]))))
    return tuple(obstacles), tuple(targets)

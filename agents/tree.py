"""The local tree of the modified RRT (paper IV-B.2): expansion from the best feasible milestone,
pruning of passed nodes, the root moved to the node being approached.

One update (``expand``): sample milestones around the robot ((2), (3), (12)–(15)), forward-simulate the
closed loop (4) under (20)–(22) toward every one of them at once, keep those whose predicted path (and
the braking distance after it) stays clear of the known map, order them by R(q) ((16) or (17)) and
make the best one the child of the current configuration. The tree keeps the other feasible milestones
as siblings for the viewer; when the robot comes within ε of the child, everything hanging from the
old root is pruned, the child becomes the root and the next update grows from it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from hysense.agents.control import Gains, Limits, Rollout, forward_simulate, stopping_distance
from hysense.agents.known_map import KnownMap
from hysense.agents.sampler import Milestones, sample_milestones

if TYPE_CHECKING:
    from hysense.runtime.sections import PlannerCfg

ValueFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (end poses (N, 3), milestones (N, 2)) -> (N,)


@dataclasses.dataclass(frozen=True)
class Expansion:
    """Everything one update computed (for the viewer, the tests and the bench)."""

    milestones: Milestones
    rollout: Rollout | None
    feasible: np.ndarray  # (N,) bool
    value: np.ndarray  # (N,) ordering key (−inf for infeasible)
    best: int | None  # index of the chosen milestone, None if no sample is feasible


@dataclasses.dataclass
class Node:
    xy: tuple[float, float]
    theta: float
    value: float
    path: np.ndarray  # (k, 3) predicted poses from the parent to this node
    parent: int | None


@dataclasses.dataclass
class LocalTree:
    """Nodes of the local tree; ``child`` is the node being approached (the next root)."""

    nodes: list[Node] = dataclasses.field(default_factory=list)
    root: int | None = None
    child: int | None = None
    committed_at: float = 0.0  # sim time of the last update
    updates: int = 0

    @property
    def goal(self) -> tuple[float, float] | None:
        return None if self.child is None else self.nodes[self.child].xy

    @property
    def committed_path(self) -> np.ndarray | None:
        return None if self.child is None else self.nodes[self.child].path

    def clear(self) -> None:
        self.nodes, self.root, self.child = [], None, None

    def due(self, xy: tuple[float, float], epsilon: float) -> bool:
        """An update is due when there is no child, or the robot is within ε of it (the new root)."""
        g = self.goal
        return g is None or math.hypot(g[0] - xy[0], g[1] - xy[1]) <= epsilon

    def commit(self, pose: tuple[float, float, float], exp: Expansion, t: float) -> bool:
        """Prune the passed nodes, make the node being approached (or the robot's pose) the root, and
        attach the feasible milestones of ``exp`` as its children, the best one as ``child``."""
        if self.child is not None:
            old = self.nodes[self.child]
            root = Node(old.xy, old.theta, old.value, old.path[-1:], None)
        else:
            root = Node((float(pose[0]), float(pose[1])), float(pose[2]), 0.0,
                        np.asarray([pose], dtype=float), None)
        self.nodes = [root]
        self.root, self.child = 0, None
        self.committed_at = t
        self.updates += 1
        if exp.best is None or exp.rollout is None:
            return False
        order = np.flatnonzero(exp.feasible)
        for i in order:
            path = exp.rollout.path(int(i))
            self.nodes.append(Node((float(exp.milestones.xy[i, 0]), float(exp.milestones.xy[i, 1])),
                                   float(path[-1, 2]), float(exp.value[i]), path, 0))
            if i == exp.best:
                self.child = len(self.nodes) - 1
        return True

    def remaining_path(self, xy: tuple[float, float]) -> np.ndarray | None:
        """The committed path from the pose nearest to the robot onward, (k, 2)."""
        p = self.committed_path
        if p is None:
            return None
        d = np.hypot(p[:, 0] - xy[0], p[:, 1] - xy[1])
        i = int(np.argmin(d))
        return np.vstack([np.asarray(xy, dtype=float)[None], p[i:, :2]])


def expand(pose: tuple[float, float, float], vel: tuple[float, float], scan_angles: np.ndarray,
           scan_ranges: np.ndarray, km: KnownMap, value_fn: ValueFn, rng: np.random.Generator, *,
           cfg: PlannerCfg, gains: Gains, lim: Limits, n: int | None = None) -> Expansion:
    """One tree update from ``pose`` (see the module doc)."""
    c = cfg
    n = int(c.samples if n is None else n)
    ms = sample_milestones(pose, vel[0], scan_angles, scan_ranges, n, rng, v_max=lim.v_max,
                           a=c.a, b=c.b, c=c.c, d=c.d, l0=c.l0)
    if len(ms) == 0:
        return Expansion(ms, None, np.zeros(0, dtype=bool), np.zeros(0), None)
    keep = ms.length >= c.min_step
    roll = forward_simulate(pose, vel, ms.xy, gains, lim, c.horizon, c.sim_dt, c.epsilon)
    feasible = roll.reached & keep
    if feasible.any():
        idx = np.flatnonzero(feasible)
        free = km.paths_free(roll.pose[:, idx, :2], roll.steps[idx])
        feasible[idx] = free
    if feasible.any():
        # the braking distance after the milestone must be clear too, so that the robot can stop there
        idx = np.flatnonzero(feasible)
        end = roll.end[idx]
        stop = stopping_distance(roll.end_speed[idx], lim) + km.cell
        tip = end[:, :2] + stop[:, None] * np.stack([np.cos(end[:, 2]), np.sin(end[:, 2])], axis=1)
        feasible[idx] = km.segments_free(end[:, :2], tip)
    value = np.full(len(ms), -np.inf)
    best = None
    if feasible.any():
        idx = np.flatnonzero(feasible)
        end = roll.end[idx].copy()
        end[:, :2] = ms.xy[idx]
        value[idx] = value_fn(end, ms.xy[idx])
        best = int(idx[int(np.argmax(value[idx]))])
    return Expansion(ms, roll, feasible, value, best)

"""Target assignment rules: the paper's, Hungarian with marginal information, random, greedy-nearest.

Every rule is a pure function of the robots' distances to the candidate targets (unclassified, with
known geometry) and of the targets' information values; it returns ``{robot: [target, …]}`` with an
entry (possibly empty) for every robot given. Distances are Euclidean, from the robot's reported
position to the target's polygon (0 inside it); see :func:`distance_matrix`.

- ``paper`` (§IV-A: "with every event, the detected targets are assigned to the nearest robotic
  sensor", "based on a tradeoff between distance and expected information benefit"): pairs (i, j) are
  taken greedily by the score V_j − β·d_ij, highest first, each target once, at most ``max_per_robot``
  targets per robot. Without the capacity limit this is exactly "every target to its nearest robot"
  (V_j is the same for every robot); the capacity is where V trades against distance: a robot keeps
  the targets with the best V − β·d and the others go to the next nearest robot with room.
- ``hungarian``: utility u_ij = m_j − β·d_ij (+ ``hysteresis`` bits for a pair already assigned),
  where m_j is the marginal information of the robot on target j: V_j for its first robot, and
  E_z[V(b_z)] given the n robots already committed for its (n+1)-th. One ``linear_sum_assignment``:
  rows are robot slots (``max_per_robot`` per robot), columns are target slots (j, s) worth the
  marginal information of an (s+1)-th robot, plus a zero-utility "explore" column per row (a robot
  takes nothing rather than a target worth less than its trip). Slot values are non-increasing in s
  (information is submodular), so the optimum fills a target's slots in order. A robot must not fill
  two slots of one target: when the relaxation does that, only one designated slot-row of that robot
  may take that target and the problem is solved again (exact while a robot has at most
  ``max_per_robot`` such targets, which the tests check against brute force).
- ``random`` (Table I row 3, no information value): a robot keeps its target until it is classified,
  otherwise it draws one uniformly among the candidates not held by another robot (among all
  candidates if every one is held).
- ``greedy-nearest``: one target per robot, (robot, target) pairs by increasing distance, each target
  once while untaken targets remain, then the nearest one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from runtime import geometry as geo

Assignment = dict[int, list[int]]

_FORBIDDEN = -1e9  # utility of a pair that must not be chosen


def distance_matrix(positions: np.ndarray, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(R, T) Euclidean distance from each robot position (R, 2) to each target polygon (0 inside)."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = np.zeros((len(pos), len(polygons)))
    for j, poly in enumerate(polygons):
        if len(pos):
            out[:, j] = geo.point_polygon_distance(np.asarray(poly, dtype=float), pos)
    return out


def _empty(robots: Sequence[int]) -> Assignment:
    return {int(r): [] for r in robots}


def assign_paper(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray, values: np.ndarray,
                 beta: float, max_per_robot: int) -> Assignment:
    """The paper's rule: greedy on V_j − β·d_ij, each target to one robot, capacity ``max_per_robot``.

    Ties break on (robot id, target id) so that the result is deterministic."""
    out = _empty(robots)
    if not len(robots) or not len(targets):
        return out
    v = np.asarray(values, dtype=float)
    score = v[None, :] - beta * np.asarray(dist, dtype=float)
    pairs = sorted((-score[i, j], robots[i], targets[j])
                   for i in range(len(robots)) for j in range(len(targets)))
    taken: set[int] = set()
    for _, r, t in pairs:
        if t in taken or len(out[r]) >= max_per_robot:
            continue
        out[r].append(int(t))
        taken.add(t)
    return out


def assign_hungarian(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray,
                     slot_values: np.ndarray, beta: float, max_per_robot: int,
                     current: Mapping[int, Sequence[int]] | None = None,
                     hysteresis: float = 0.0) -> Assignment:
    """Marginal information minus β·distance, solved with linear_sum_assignment (module docstring).

    ``slot_values[j, s]`` is the value of an (s+1)-th robot on target j (s = 0: V_j), made
    non-increasing in s. ``current`` is the assignment in force: its pairs get ``hysteresis`` extra
    bits, so that a new plan must beat the old one by that much before robots switch (no flip-flop
    between near-equal options)."""
    out = _empty(robots)
    n_r, n_t = len(robots), len(targets)
    if not n_r or not n_t:
        return out
    d = np.asarray(dist, dtype=float).reshape(n_r, n_t)
    sv = np.minimum.accumulate(np.asarray(slot_values, dtype=float).reshape(n_t, -1), axis=1)
    n_s = min(sv.shape[1], n_r)
    pair = -beta * d
    if current:
        col = {t: j for j, t in enumerate(targets)}
        for i, r in enumerate(robots):
            for t in current.get(r, ()):
                if t in col:
                    pair[i, col[t]] += hysteresis
    m = max(1, int(max_per_robot))
    # rows: robot i's copies c = 0..m-1; columns: target slots (j, s), then one explore column per row
    rows = [(i, c) for i in range(n_r) for c in range(m)]
    cols = [(j, s) for j in range(n_t) for s in range(n_s)]
    base = np.array([[sv[j, s] + pair[i, j] for (j, s) in cols] for (i, _c) in rows])
    explore = np.full((len(rows), len(rows)), _FORBIDDEN)
    np.fill_diagonal(explore, 0.0)
    # designated[(i, j)] = the only copy of robot i allowed to take target j, once the relaxation
    # put robot i on two slots of j (a robot cannot be two robots on one target)
    designated: dict[tuple[int, int], int] = {}
    while True:
        u = base.copy()
        for (i, j), c_ok in designated.items():
            for c in range(m):
                if c != c_ok:
                    u[i * m + c, j * n_s:(j + 1) * n_s] = _FORBIDDEN
        full = np.concatenate([u, explore], axis=1)
        ri, ci = linear_sum_assignment(full, maximize=True)
        chosen = [(rows[a][0], cols[b][0]) for a, b in zip(ri, ci, strict=True)
                  if b < len(cols) and full[a, b] > 0]
        seen: set[tuple[int, int]] = set()
        doubles: list[tuple[int, int]] = []
        for p in chosen:
            if p in seen:
                doubles.append(p)
            seen.add(p)
        if not doubles:
            break
        for i, j in doubles:
            taken = {c for (ii, _jj), c in designated.items() if ii == i}
            free = [c for c in range(m) if c not in taken]
            designated[(i, j)] = free[0] if free else len(taken) % m
    for i, j in sorted(set(chosen)):
        out[robots[i]].append(int(targets[j]))
    for i, r in enumerate(robots):
        out[r].sort(key=lambda t, i=i: (d[i, list(targets).index(t)], t))
    return out


def assign_random(robots: Sequence[int], targets: Sequence[int], current: Mapping[int, Sequence[int]],
                  rng: np.random.Generator) -> Assignment:
    """Random search (Table I row 3): keep a held candidate, else draw uniformly (module docstring).

    Robots draw in increasing id order, so the result depends only on the RNG stream and the inputs."""
    out = _empty(robots)
    cand = [int(t) for t in targets]
    if not cand:
        return out
    held: dict[int, int] = {}
    for r in sorted(robots):
        keep = [t for t in current.get(r, ()) if t in cand]
        if keep:
            held[r] = keep[0]
    for r in sorted(robots):
        if r in held:
            out[r] = [held[r]]
            continue
        free = [t for t in cand if t not in held.values()]
        pool = free or cand
        t = pool[int(rng.integers(len(pool)))]
        held[r] = t
        out[r] = [t]
    return out


def assign_greedy_nearest(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray) -> Assignment:
    """Nearest candidate per robot, no information value (module docstring)."""
    out = _empty(robots)
    if not len(robots) or not len(targets):
        return out
    d = np.asarray(dist, dtype=float)
    pairs = sorted((d[i, j], robots[i], targets[j]) for i in range(len(robots)) for j in range(len(targets)))
    taken: set[int] = set()
    for _, r, t in pairs:
        if out[r] or t in taken:
            continue
        out[r] = [int(t)]
        taken.add(t)
    for i, r in enumerate(robots):
        if not out[r]:
            out[r] = [int(targets[int(np.argmin(d[i]))])]
    return out


def assignment_utility(assignment: Mapping[int, Sequence[int]], robots: Sequence[int],
                       targets: Sequence[int], dist: np.ndarray, slot_values: np.ndarray,
                       beta: float) -> float:
    """Σ over targets of the slot values of its robots (1st, 2nd, … in any order: the sum does not
    depend on the order) minus β × the distances of every (robot, target) pair. The objective the
    Hungarian rule maximises (without the hysteresis bonus)."""
    sv = np.asarray(slot_values, dtype=float).reshape(len(targets), -1)
    d = np.asarray(dist, dtype=float)
    ri = {r: i for i, r in enumerate(robots)}
    tj = {t: j for j, t in enumerate(targets)}
    count = dict.fromkeys(targets, 0)
    total = 0.0
    for r, ts in assignment.items():
        for t in ts:
            j = tj[t]
            total += sv[j, count[t]] - beta * d[ri[r], j]
            count[t] += 1
    return total

"""Target assignment rules: the paper's, Hungarian with marginal information, information per metre
(ours), random, greedy-nearest.

Every rule is a pure function of the robots' distances to the candidate targets (unclassified, with
known geometry) and of the targets' information values; it returns ``{robot: [target, …]}`` with an
entry (possibly empty) for every robot given. Distances are Euclidean, from the robot's reported
position to the target's polygon (0 inside it); see :func:`distance_matrix`.

- ``paper`` (§IV-A: "with every event, the detected targets are assigned to the nearest robotic
  sensor"): every target to its nearest robot, with no limit on how many one robot holds. It is
  computed as pairs (i, j) taken greedily by the score V_j − β·d_ij, highest first, each target once;
  V_j is the same for every robot, so this is exactly "every target to its nearest robot". The
  trade-off between distance and information benefit (§I) is then the agent's: its ordering (17)
  sums over all the targets N_i assigned to it, each weighted by V(j), so the robot heads for the
  nearby ones worth most. An optional ``max_per_robot`` caps the targets per robot (not the paper's:
  a target then goes to a farther robot while its nearest one is full, and jumps back once that one
  has room, after the farther robot has already travelled toward it).
- ``hungarian``: utility u_ij = m_j − β·d_ij (+ ``hysteresis`` bits for a pair already assigned),
  where m_j is the marginal information of the robot on target j, in two exact
  ``linear_sum_assignment`` stages. Stage 1 (one robot per target): rows are robot slots
  (``max_per_robot`` per robot: expanded), columns targets worth V_j; a robot's first target is
  compulsory while some target has no robot (a robot left idle would explore, spending distance for
  nothing when targets are known), its further targets are taken only for a positive utility (a
  private zero-utility "explore" column per row). Stage 2: robots left with nothing (more robots than
  targets) may join a covered target, one target each; the columns are target slots (j, s) for
  s ≥ n_j, worth the marginal information of an (s+1)-th robot given the n_j committed,
  E_z[V(b_z)] (non-increasing in s: information is submodular, so slots fill in order); a robot
  joins only for a positive utility. Each stage is optimal (the tests check both against brute force).
- ``info-gain`` (ours, beyond the paper): one target per robot, greedy on the expected information
  of the next reading per metre of travel, with the value of a 2nd, 3rd … robot's reading for a
  target already taken; readings worth less than a threshold are skipped (``assign_info_gain``).
- ``info-voi`` (ours, beyond the paper): one target per robot, greedy on the expected rise in
  correctly classified targets of a reading less its distance at the rate of the best next step
  (``assign_info_voi``).
- ``info-tau`` (ours, beyond the paper): one target per robot, greedy on the expected rise of the
  score (targets confirmed at τ less wrong_cost × wrong) of n = 1…3 more accurate readings, with the
  wide readings their route brings, per metre of that route; a second robot joins a target only when
  its own readings add to what the first one's are expected to bring, at a better rate than anything
  else it could reach (``assign_info_tau``). With ``coordinator.tau_secondary`` the targets nobody
  holds that are still worth reading then go to their nearest robot after its own (coordinator/tau.py).
- ``random-assignment`` (not the paper's row 3: it discards distance as well as information): a
  robot keeps its target until it is classified, otherwise it draws one uniformly among the
  candidates not held by another robot (among all candidates if every one is held).
- ``info-flat`` (the paper's row 3) is ``paper`` with every V_j the same constant.
- ``greedy-nearest``: one target per robot, (robot, target) pairs by increasing distance, each target
  once while untaken targets remain, then the nearest one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

Assignment = dict[int, list[int]]

_FORBIDDEN = -1e9  # utility of a pair that must not be chosen
PRIORITY = 1e4  # bits: more than any sum of utilities; makes "every robot employed" come first


def distance_matrix(positions: np.ndarray, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(R, T) Euclidean distance from each robot position (R, 2) to each target polygon (0 inside).

    geo.point_polygon_distance for every pair, with its arithmetic (so the same to the bit: the
    assignment breaks ties on these numbers), but for all polygons with the same vertex count at once:
    a dozen targets took a dozen calls of a dozen numpy operations each, on the coordinator's
    critical path whenever the assignment is recomputed."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = np.zeros((len(pos), len(polygons)))
    if not len(pos) or not len(polygons):
        return out
    groups: dict[int, list[int]] = {}
    for j, poly in enumerate(polygons):
        groups.setdefault(len(poly), []).append(j)
    px, py = pos[:, 0, None, None], pos[:, 1, None, None]  # (R, 1, 1)
    for js in groups.values():
        a = np.stack([np.asarray(polygons[j], dtype=float) for j in js])  # (G, n, 2)
        ab = np.roll(a, -1, axis=1) - a
        ax, ay, bx, by = a[..., 0], a[..., 1], ab[..., 0], ab[..., 1]  # (G, n)
        apx, apy = px - ax, py - ay  # (R, G, n)
        t = np.clip((apx * bx + apy * by) / (bx * bx + by * by), 0.0, 1.0)
        dx, dy = px - (ax + t * bx), py - (ay + t * by)
        d = np.sqrt(dx * dx + dy * dy).min(axis=2)
        inside = np.all(bx * apy - by * apx >= -1e-12, axis=2)
        out[:, js] = np.where(inside, 0.0, d)
    return out


def _empty(robots: Sequence[int]) -> Assignment:
    return {int(r): [] for r in robots}


def assign_paper(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray, values: np.ndarray,
                 beta: float, max_per_robot: int | None = None) -> Assignment:
    """The paper's rule (§IV-A): greedy on V_j − β·d_ij, each target to one robot; with
    ``max_per_robot`` None (the paper) every target goes to its nearest robot, otherwise at most that
    many targets per robot.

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
        if t in taken or (max_per_robot is not None and len(out[r]) >= max_per_robot):
            continue
        out[r].append(int(t))
        taken.add(t)
    return out


def _lsa(utility: np.ndarray) -> list[tuple[int, int]]:
    """Maximise Σ utility over (row, column) pairs, each row and column at most once, any row may take
    nothing (a private zero-utility "explore" column per row). The chosen pairs of positive utility."""
    n_rows, n_cols = utility.shape
    if not n_rows or not n_cols:
        return []
    explore = np.full((n_rows, n_rows), _FORBIDDEN)
    np.fill_diagonal(explore, 0.0)
    full = np.concatenate([utility, explore], axis=1)
    from scipy.optimize import linear_sum_assignment  # noqa: PLC0415 - 0.3 s to import; only this rule needs it

    ri, ci = linear_sum_assignment(full, maximize=True)
    return [(int(a), int(b)) for a, b in zip(ri, ci, strict=True) if b < n_cols and full[a, b] > 0]


def assign_hungarian(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray,
                     slot_values: np.ndarray, beta: float, max_per_robot: int,
                     current: Mapping[int, Sequence[int]] | None = None,
                     hysteresis: float = 0.0, busy: bool = True) -> Assignment:
    """Marginal information minus β·distance, solved with linear_sum_assignment (module docstring).

    ``slot_values[j, s]`` is the value of an (s+1)-th robot on target j (s = 0: V_j), made
    non-increasing in s. ``current`` is the assignment in force: its pairs get ``hysteresis`` extra
    bits, so that a new plan must beat the old one by that much before robots switch (no flip-flop
    between near-equal options). ``busy``: in stage 1 every robot takes a first target while there
    are targets nobody has, whatever the distance (lexicographic: robots employed first, utility
    second); without it a robot explores rather than take a trip worth less than its cost."""
    out = _empty(robots)
    n_r, n_t = len(robots), len(targets)
    if not n_r or not n_t:
        return out
    d = np.asarray(dist, dtype=float).reshape(n_r, n_t)
    sv = np.minimum.accumulate(np.asarray(slot_values, dtype=float).reshape(n_t, -1), axis=1)
    pair = -beta * d
    if current:
        col = {t: j for j, t in enumerate(targets)}
        for i, r in enumerate(robots):
            for t in current.get(r, ()):
                if t in col:
                    pair[i, col[t]] += hysteresis
    m = max(1, int(max_per_robot))
    # stage 1: rows are robot slots (i, c), columns targets (each target at most one robot here)
    rows = [(i, c) for i in range(n_r) for c in range(m)]
    u1 = np.array([[sv[j, 0] + pair[i, j] + (PRIORITY if busy and c == 0 else 0.0) for j in range(n_t)]
                   for (i, c) in rows])
    committed = np.zeros(n_t, dtype=int)
    held: list[list[int]] = [[] for _ in range(n_r)]
    for a, j in _lsa(u1):
        held[rows[a][0]].append(j)
        committed[j] += 1
    # stage 2: robots left with nothing help covered targets, one each, valued by the marginal
    # information of one more robot given those committed; columns are target slots (j, s), s ≥ n_j
    free = [i for i in range(n_r) if not held[i]]
    cols = [(j, s) for j in range(n_t) if committed[j] for s in range(committed[j], sv.shape[1])]
    if free and cols:
        u2 = np.array([[sv[j, s] + pair[i, j] for (j, s) in cols] for i in free])
        for a, b in _lsa(u2):
            held[free[a]].append(cols[b][0])
    for i, r in enumerate(robots):
        out[r] = [t for _, t in sorted((float(d[i, j]), int(targets[j])) for j in held[i])]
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


def _one_each(out: Assignment, pairs: Sequence[tuple[Any, int, int]], taken: set[int]) -> None:
    """Take ``pairs`` (score, robot, target), best first, giving a robot that has none the target of
    its pair if no robot holds it yet: each robot one target, each target once. ``taken`` grows."""
    for _, r, t in pairs:
        if out[r] or t in taken:
            continue
        out[r] = [int(t)]
        taken.add(t)


def assign_greedy_nearest(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray) -> Assignment:
    """Nearest candidate per robot, no information value (module docstring)."""
    out = _empty(robots)
    if not len(robots) or not len(targets):
        return out
    d = np.asarray(dist, dtype=float)
    pairs = sorted((d[i, j], robots[i], targets[j]) for i in range(len(robots)) for j in range(len(targets)))
    taken: set[int] = set()
    _one_each(out, pairs, taken)
    for i, r in enumerate(robots):
        if not out[r]:
            out[r] = [int(targets[int(np.argmin(d[i]))])]
    return out


def assign_info_gain(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray, slot_values: np.ndarray,
                     v_min: float, offset: float, needed: Sequence[int] | None = None) -> Assignment:
    """Ours, beyond the paper: information gained per metre, one target per robot.

    ``slot_values[j, s]`` is the expected information of an (s+1)-th reading of target j given the s
    already committed (s = 0: V_j, the paper's conditional mutual information; made non-increasing
    in s). Pairs are taken greedily by slot_values[j, n_j] / (d_ij + offset), highest first, where n_j
    counts the robots already given target j: a second robot joins a target only when the second
    reading is worth more per metre than anything else it could reach. A pair whose reading is worth
    less than ``v_min`` bits is never taken for its information. (Greedy allocation of a submodular
    value is within a factor 1/2 of the optimum.)

    A robot left with nothing worth its trip goes to the nearest of ``needed`` (the targets the
    stopping rule still needs, e.g. not yet measured) that no robot holds, else explores (16): when
    no reading is worth its distance, the mission is best ended at the least cost.

    Ties break on (robot id, target id), so the result is deterministic."""
    out = _empty(robots)
    n_r, n_t = len(robots), len(targets)
    if not n_r or not n_t:
        return out
    d = np.asarray(dist, dtype=float).reshape(n_r, n_t)
    sv = np.minimum.accumulate(np.asarray(slot_values, dtype=float).reshape(n_t, -1), axis=1)
    committed = np.zeros(n_t, dtype=int)
    free = set(range(n_r))
    while free:
        best: tuple[float, int, int, int] | None = None
        for i in sorted(free):
            for j in range(n_t):
                s = committed[j]
                if s >= sv.shape[1] or sv[j, s] < v_min:
                    continue
                key = (-sv[j, s] / (d[i, j] + offset), robots[i], targets[j], j)
                if best is None or key < best:
                    best = key
        if best is None:
            break
        _, r, t, j = best
        i = list(robots).index(r)
        out[r] = [int(t)]
        committed[j] += 1
        free.discard(i)
    col = {t: j for j, t in enumerate(targets)}
    rest = [col[t] for t in (needed or ()) if t in col]
    taken = {out[r][0] for r in robots if out[r]}
    pairs = sorted((d[i, j], robots[i], targets[j]) for i in sorted(free) for j in rest)
    _one_each(out, pairs, taken)
    return out


def assign_info_voi(robots: Sequence[int], targets: Sequence[int], dist: np.ndarray, gains: np.ndarray,
                    offset: float) -> Assignment:
    """Ours, beyond the paper: classification gain less distance at the rate of the best next step.

    ``gains[j]`` is G_j, the expected rise in the probability that target j counts in W from one more
    reading (``info.classification_gain``). η (30) is a ratio, (W1 − W0) / D; a ratio is maximised
    where gain − λ·distance is, with λ the ratio itself (Dinkelbach). λ is taken as the best ratio a
    single next step offers, λ = max_ij G_j / (d_ij + offset), and pairs are taken greedily by
    G_j − λ·d_ij, each target once and one target per robot, while targets remain: a far target is
    worth its trip only if it brings more than the distance costs at that rate, and a target nobody
    needs for information is still the cheapest way to the stopping rule.

    Ties break on (robot id, target id), so the result is deterministic."""
    out = _empty(robots)
    n_r, n_t = len(robots), len(targets)
    if not n_r or not n_t:
        return out
    d = np.asarray(dist, dtype=float).reshape(n_r, n_t)
    g = np.asarray(gains, dtype=float).reshape(n_t)
    lam = float(np.max(g[None, :] / (d + offset)))
    score = g[None, :] - lam * d
    pairs = sorted((-score[i, j], robots[i], targets[j]) for i in range(n_r) for j in range(n_t))
    taken: set[int] = set()
    _one_each(out, pairs, taken)
    return out


def assign_info_tau(robots: Sequence[int], targets: Sequence[int], gain: Callable[[int, int, int], float],
                    wide: np.ndarray, travel: np.ndarray, offset: float,
                    fallback: Callable[[], np.ndarray] | None = None, min_rate: float = 1e-6) -> Assignment:
    """Ours, beyond the paper: the expected rise of the score per metre, one target per robot.

    ``gain(j, n, w)`` is the expected rise of target j's score from n accurate and w wide readings
    (coordinator/visit.py (V8), 0 for n = w = 0); ``wide[i, j, n]`` the wide readings robot i's visit
    to target j with n accurate readings brings, ``travel[i, j, n]`` its route in metres (visit.py
    (V2), (V3); index n = 1 … N, N = ``wide.shape[2] − 1``). Each target holds a plan of (n_j, w_j)
    readings, at first none. While robots are free, the (robot i, target j, n ≤ N − n_j) whose
    marginal rate

        [gain(j, n_j + n, w_j + wide[i, j, n]) − gain(j, n_j, w_j)] / (travel[i, j, n] + offset)

    is highest is taken (robot i gets target j; j's plan grows by i's readings), if it exceeds
    ``min_rate``: a second robot joins a target only when its readings add to what the first one's
    bring, at a better rate than anything else it could reach ("both pay"), and at most N accurate
    readings of one target are planned. A robot left with nothing worth its trip takes, among the
    targets nobody holds, the one of highest ``fallback()[i, j]`` (e.g. information per metre; called
    only then), else none (it explores).

    Ties break on (robot id, target id, n), so the result is deterministic."""
    out = _empty(robots)
    n_r, n_t = len(robots), len(targets)
    if not n_r or not n_t:
        return out
    wide = np.asarray(wide)
    travel = np.asarray(travel, dtype=float)
    n_max = wide.shape[2] - 1
    plan_n = [0] * n_t
    plan_w = [0] * n_t
    free = set(range(n_r))
    while free:
        best: tuple[float, int, int, int, int, int] | None = None
        for i in sorted(free):
            for j in range(n_t):
                base = gain(j, plan_n[j], plan_w[j])
                for n in range(1, n_max - plan_n[j] + 1):
                    rate = (gain(j, plan_n[j] + n, plan_w[j] + int(wide[i, j, n])) - base) / \
                        (travel[i, j, n] + offset)
                    key = (-rate, robots[i], targets[j], n, i, j)
                    if rate > min_rate and (best is None or key < best):
                        best = key
        if best is None:
            break
        _, r, t, n, i, j = best
        out[r] = [int(t)]
        plan_n[j] += n
        plan_w[j] += int(wide[i, j, n])
        free.discard(i)
    if fallback is not None and free:
        taken = {out[r][0] for r in robots if out[r]}
        f = np.asarray(fallback(), dtype=float)
        pairs = sorted((-f[i, j], robots[i], targets[j]) for i in sorted(free) for j in range(n_t))
        _one_each(out, pairs, taken)
    return out

"""The built-in policies' assignment rules (runtime/policies.py declares the policies and names these).

Each is ``rule(coord, robots, cands, dist) -> {robot: [target, …]}`` over the coordinator ``coord``
(coordinator/core.py), the live robots with a position, the candidate targets and their distances
(robots × cands); the rules themselves are in coordinator/assign.py and coordinator/tau.py. A rule is
called only after an event (§IV-A) and may keep state on ``coord`` (the commitment of ours).
"""

from __future__ import annotations

import numpy as np

from hysense.coordinator import assign as asg
from hysense.coordinator.core import MAX_SLOTS, Coordinator
from hysense.coordinator.info import classification_gain


def _uncounted(c: Coordinator, cands: list[int], dist: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The candidates the stopping rule still counts (``Coordinator.not_counted``) and their columns."""
    keep = c.not_counted(cands)
    if len(keep) < len(cands):
        return keep, dist[:, [cands.index(j) for j in keep]]
    return cands, dist


def info(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """The paper's rule, every target to its nearest robot (V_j the information value), or with
    ``coordinator.assignment = "hungarian"`` the Hungarian rule over the marginal information."""
    if c.cfg.assignment == "hungarian":
        sv = np.array([c.slot_values(j) for j in cands]).reshape(len(cands), MAX_SLOTS)
        return asg.assign_hungarian(robots, cands, dist, sv, c.cfg.beta, c.cfg.max_per_robot, c.assignments,
                                    c.cfg.hysteresis)
    values = np.array([c.view(j).value for j in cands])
    return asg.assign_paper(robots, cands, dist, values, c.cfg.beta)


def info_flat(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """The paper's rule with every V_j the same constant (Table I, row 3)."""
    return asg.assign_paper(robots, cands, dist, np.ones(len(cands)), c.cfg.beta)


def random_assignment(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """A random target among those the stopping rule still counts, kept until it is classified."""
    cands, _ = _uncounted(c, cands, dist)
    return asg.assign_random(robots, cands, c.assignments, c.rng)


def greedy_nearest(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """One target per robot, pairs by increasing distance, among those the stopping rule still counts."""
    cands, dist = _uncounted(c, cands, dist)
    return asg.assign_greedy_nearest(robots, cands, dist)


def info_gain(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """Expected information per metre, with commitment (``Coordinator.assign_committed``)."""
    def place(free: list[int], open_t: list[int], d: np.ndarray) -> asg.Assignment:
        sv = np.array([c.slot_values(j) for j in open_t]).reshape(len(open_t), MAX_SLOTS)
        return asg.assign_info_gain(free, open_t, d, sv, c.cfg.v_min, c.cfg.gain_offset, c.not_counted(open_t))
    return c.assign_committed(robots, cands, dist, place)


def info_voi(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """The expected rise in correctly classified targets less distance, with commitment; like the
    distance baselines, among the targets the stopping rule still counts."""
    keep = c.not_counted(cands)
    dist = dist[:, [cands.index(j) for j in keep]]
    cands = keep

    def place(free: list[int], open_t: list[int], d: np.ndarray) -> asg.Assignment:
        beliefs = [c.reg.targets[j].belief for j in open_t]
        gains = np.array([classification_gain(b.belief, c.table, b.condition, c.model.cond_prior) for b in beliefs])
        return asg.assign_info_voi(free, open_t, d, gains, c.cfg.gain_offset)
    return c.assign_committed(robots, cands, dist, place)


def info_tau(c: Coordinator, robots: list[int], cands: list[int], dist: np.ndarray) -> asg.Assignment:
    """The expected score rise per metre (coordinator/tau.py), with commitment; then the robot's own
    target first and those it may read on the way (``coordinator.tau_secondary``)."""
    out = c.assign_committed(robots, cands, dist, c.tau.assign)
    return c.tau.secondaries(out, robots, cands, dist)


def tau_plan_value(c: Coordinator, target: int) -> float:
    """info-tau's V(j) in the plan: the best expected score rise per accurate reading."""
    return c.tau.plan_value(target)

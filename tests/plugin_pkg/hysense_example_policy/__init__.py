"""An example policy of one's own: one target per robot, pairs (robot, target) taken greedily by the
target's information value per metre of travel, V_j / (d_ij + offset), highest first, each target once.
A robot left without a target explores. The agent weighs its target by the plan's V(j) in (17).

``offset`` (m, default 2) keeps a target at hand from ranking infinitely high; a scenario sets it with
``[policy] offset = 4.0`` or ``--set policy.offset=4``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hysense.runtime.policies import Policy


def value_per_metre(coord: Any, robots: list[int], cands: list[int], dist: np.ndarray) -> dict[int, list[int]]:
    """``coord`` is the coordinator: ``coord.view(j).value`` is target j's information value,
    ``coord.policy_params`` this policy's parameters; ``dist`` is (robots × cands) in m."""
    out: dict[int, list[int]] = {r: [] for r in robots}
    if not cands:
        return out
    values = np.array([coord.view(j).value for j in cands])
    rate = values[None, :] / (dist + float(coord.policy_params["offset"]))
    taken: set[int] = set()
    for flat in np.argsort(-rate, axis=None, kind="stable"):  # ties: the lower robot, then the lower target
        i, j = divmod(int(flat), len(cands))
        if not out[robots[i]] and cands[j] not in taken:
            out[robots[i]] = [cands[j]]
            taken.add(cands[j])
    return out


POLICY = Policy(
    name="value-per-metre",
    summary="one target per robot, greedy on information value per metre of travel",
    rule=value_per_metre,
    ordering="value",
    params={"offset": 2.0},
)

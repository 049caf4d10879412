"""Scoring a finished run: (30), the score of a budget mission and its curve, and the audit of
measurements. Pure functions, no processes.

The score a user reads: ``confirmed`` (targets whose MAP class is the true class with max_x b(x) ≥ τ),
``wrong`` (max_x b(x) ≥ τ on a wrong class) and ``score = confirmed − wrong_cost · wrong``. The
coordinator never sees the truth: it records, per tick at which a belief changed, each changed target's
MAP class, max b and entropy with the team's distance (``CoordState.curve``); :func:`score_curve`
joins those rows with the world's true classes into the curve of the mission.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from hysense.runtime.prior import w_count

__all__ = ["CURVE_COLUMNS", "correct_and_wrong", "entropy_bits", "eta", "gone_with_agents", "lost_ids",
           "lost_measurements", "score", "score_curve", "starting_beliefs", "unreported_measurements", "w_count"]

if TYPE_CHECKING:
    from hysense.runtime.messages import Coverage
    from hysense.runtime.scenario import Scenario


def correct_and_wrong(beliefs: Mapping[int, Sequence[float]], truth: Mapping[int, int], tau: float
                      ) -> tuple[int, int, int]:
    """(correct, wrong, classified) over targets whose largest posterior is ≥ τ.

    A target counts for W (30) when it is classified (max_x b(x) ≥ τ) with the true class; a target
    classified with another class counts as wrong; an unclassified one counts for neither.
    """
    correct = wrong = classified = 0
    for tid, b in beliefs.items():
        if not b or max(b) < tau:
            continue
        classified += 1
        x = max(range(len(b)), key=lambda i: b[i])
        if truth.get(tid) == x:
            correct += 1
        else:
            wrong += 1
    return correct, wrong, classified


CURVE_COLUMNS = ("tick", "distance", "confirmed", "wrong", "entropy")


def score(confirmed: int, wrong: int, wrong_cost: float) -> float:
    """confirmed − wrong_cost · wrong."""
    return confirmed - wrong_cost * wrong


def entropy_bits(b: Sequence[float]) -> float:
    """H(X) of a belief in bits (0 log 0 = 0), as the coordinator computes it."""
    return float(-sum(p * math.log2(p) for p in b if p > 0))


def score_curve(rows: Iterable[Any], start: Mapping[int, Sequence[float]], truth: Mapping[int, int],
                tau: float) -> list[list[float]]:
    """The mission's curve: one row ``[tick, distance, confirmed, wrong, entropy]`` per coordinator row.

    ``rows`` are ``CurveRow``s (k, distance, changes of (target, map_class, top, entropy)) in order;
    every target starts from ``start`` (its belief at t = 0: a target the coordinator never heard of
    stays there) and takes each change as it comes. ``confirmed`` and ``wrong`` count as
    :func:`correct_and_wrong` does; ``entropy`` is the sum of H(X) over every target, bits."""
    state: dict[int, tuple[int, float, float]] = {}
    for tid, b in start.items():
        x = max(range(len(b)), key=lambda i: b[i]) if b else -1
        state[tid] = (x, max(b) if b else 0.0, entropy_bits(b))
    out = []
    for row in rows:
        for c in row.changes:
            state[int(c.target)] = (int(c.map_class), float(c.top), float(c.entropy))
        confirmed = wrong = 0
        for tid, (x, top, _) in state.items():
            if top >= tau:
                if truth.get(tid) == x:
                    confirmed += 1
                else:
                    wrong += 1
        h = sum(v[2] for v in state.values())
        out.append([int(row.k), round(float(row.distance), 3), confirmed, wrong, round(h, 4)])
    return out


def starting_beliefs(scenario: Scenario) -> dict[int, list[float]]:
    """Every target's belief at t = 0 (runtime/prior.py): its prior knowledge for a target known a
    priori (its prior, survey and, where known, λ), the model's prior for the others."""
    from hysense.runtime import prior as pk

    sm = scenario.sensor_model
    known = set(scenario.known_target_ids())
    out = {}
    for t in scenario.targets:
        if t.id not in known:
            out[t.id] = [float(p) for p in sm.prior]
            continue
        k = pk.PriorKnowledge.of(t)
        b = pk.starting_belief(k.prior or sm.prior, sm.wide, k.survey, k.condition, sm.condition_prior)
        out[t.id] = [float(p) for p in b]
    return out


def eta(w1: int, w0: int, distance: float) -> float:
    """(30): η = (W1 − W0) / D, D the group's total distance (0 when nobody moved)."""
    return (w1 - w0) / distance if distance > 0 else 0.0


def lost_ids(held: Iterable[tuple[int, int]] | Mapping[tuple[int, int], int],
             fused: Iterable[tuple[int, int]], until: int | None = None) -> set[tuple[int, int]]:
    """The ids of the measurements some agent holds (reported) that the coordinator has not fused.

    ``held`` may map each id to the tick it was taken at; then only those taken up to ``until`` (the
    tick the mission ended at, Done's k) count: the world may step past Done before Done reaches it,
    and an agent then logs measurements of a tick after the mission, which no one is owed."""
    if until is not None and isinstance(held, Mapping):
        held = [i for i, k in held.items() if k <= until]
    return {(a, b) for a, b in held} - {(a, b) for a, b in fused}


def lost_measurements(held: Iterable[tuple[int, int]] | Mapping[tuple[int, int], int],
                      fused: Iterable[tuple[int, int]], until: int | None = None) -> int:
    """How many :func:`lost_ids` there are."""
    return len(lost_ids(held, fused, until))


def unreported_measurements(taken: int, fused: Iterable[tuple[int, int]], held: Mapping[tuple[int, int], int],
                            until: int, gone: Iterable[tuple[int, int]] = ()) -> int:
    """Of the ``taken`` measurements the world counts up to tick ``until`` (Done's k), how many the
    coordinator has not fused: in flight when a process was killed, or in a report that never came.
    A fused measurement an agent logged as taken after ``until`` is not one of them (the world may
    step past Done before Done reaches it); one whose tick is unknown counts as taken in time.
    ``gone`` (taken up to ``until``; :func:`gone_with_agents`) went with an agent that died or stopped
    before it logged them: those not fused are not counted here, but there."""
    fused_ids = {(a, b) for a, b in fused}
    in_time = sum(1 for i in fused_ids if held.get(i, until) <= until)
    return taken - in_time - len({(a, b) for a, b in gone} - fused_ids)


def gone_with_agents(holding: Iterable[tuple[int, int, int]], fused: Iterable[tuple[int, int]],
                     until: int | None) -> set[tuple[int, int]]:
    """The ids of the measurements, taken up to tick ``until``, that went to a robot whose agent is gone
    at the end and that no Command of it acknowledged (``Truth.gone_holding``: (robot, seq, k)), and
    that the coordinator has not fused. The agent died or stopped before it logged them, and no
    incarnation of it came back to be sent them again: they went with it, a loss of the fault
    itself. One it logged after all (a stopped agent continued after the mission) is among them."""
    fused_ids = {(a, b) for a, b in fused}
    return {(a, b) for a, b, k in holding if until is None or k <= until} - fused_ids


def coverage_share(msg: Coverage | None, scenario: Scenario) -> float | None:
    """The share of the coverage cells outside every obstacle of the scenario (known or not) that the
    team's wide FOV saw, from the coordinator's last ``Coverage`` (None without one)."""
    if msg is None:
        return None
    from hysense.runtime import coverage as cov

    seen = cov.decode_rows(msg.rows, msg.nx, msg.ny)
    spec = cov.GridSpec((msg.nx * msg.cell, msg.ny * msg.cell), msg.cell)
    free = cov.free_cells(spec, [o.polygon for o in scenario.obstacles])
    n = int(free.sum())
    return round(float((seen & free).sum() / n), 4) if n else None

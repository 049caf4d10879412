"""Scoring a finished run: (30) and the audit of measurements. Pure functions, no processes."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

from runtime.prior import w_count

__all__ = ["correct_and_wrong", "eta", "lost_ids", "lost_measurements", "starting_beliefs",
           "unreported_measurements", "w_count"]

if TYPE_CHECKING:
    from runtime.scenario import Scenario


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


def starting_beliefs(scenario: Scenario) -> dict[int, list[float]]:
    """Every target's belief at t = 0 (runtime/prior.py): its prior knowledge for a target known a
    priori (its prior, survey and, where known, λ), the model's prior for the others."""
    from runtime import prior as pk

    sm = scenario.sensor_model
    known = set(scenario.known_target_ids())
    out = {}
    for t in scenario.targets:
        if t.id not in known:
            out[t.id] = [float(p) for p in sm.prior]
            continue
        k = pk.PriorKnowledge.of(t)
        b = pk.starting_belief(k.prior or sm.prior, sm.wide, k.survey, k.condition, sm.condition_prior)  # type: ignore[arg-type]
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
    return set(map(tuple, held)) - set(map(tuple, fused))


def lost_measurements(held: Iterable[tuple[int, int]] | Mapping[tuple[int, int], int],
                      fused: Iterable[tuple[int, int]], until: int | None = None) -> int:
    """How many :func:`lost_ids` there are."""
    return len(lost_ids(held, fused, until))


def unreported_measurements(taken: int, fused: Iterable[tuple[int, int]], held: Mapping[tuple[int, int], int],
                            until: int) -> int:
    """Of the ``taken`` measurements the world counts up to tick ``until`` (Done's k), how many the
    coordinator has not fused: in flight when a process was killed, or in a report that never came.
    A fused measurement an agent logged as taken after ``until`` is not one of them (the world may
    step past Done before Done reaches it); one whose tick is unknown counts as taken in time."""
    in_time = sum(1 for i in set(map(tuple, fused)) if held.get(i, until) <= until)
    return taken - in_time


def coverage_share(msg: object | None, scenario: Scenario) -> float | None:
    """The share of the coverage cells outside every obstacle of the scenario (known or not) that the
    team's wide FOV saw, from the coordinator's last ``Coverage`` (None without one)."""
    if msg is None:
        return None
    from runtime import coverage as cov

    seen = cov.decode_rows(msg.rows, msg.nx, msg.ny)  # type: ignore[attr-defined]
    spec = cov.GridSpec((msg.nx * msg.cell, msg.ny * msg.cell), msg.cell)  # type: ignore[attr-defined]
    free = cov.free_cells(spec, [o.polygon for o in scenario.obstacles])
    n = int(free.sum())
    return round(float((seen & free).sum() / n), 4) if n else None

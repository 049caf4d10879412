"""The score curve of a mission against team distance, and its mean over a sweep's runs. Pure functions.

A run's ``curve`` (result.json, launch/score.py) has a row ``[tick, distance, confirmed, wrong, entropy]``
at every tick at which a belief changed and at the mission's end. Its score, confirmed − wrong_cost ·
wrong, is a step function of the team's distance d: the value of the last row with distance ≤ d (the
first row's before it). Beyond the run's end it keeps its last value: a run that ended early (every
target classified) keeps its score, and a run under a time budget that drove less has spent what it
had. A budget run ends at the first tick at which its distance reached the budget, a little past it:
read against a budget X, a row's distance counts as at most X, so the curve ends at the run's score.
The *area* of a curve is its mean over the distance axis [0, X], X the distance budget (the
run's own final distance without one): the score a user would have read on average had the mission
been stopped at any distance up to the budget, so it rewards confirming early as well as confirming
much.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

DISTANCE, CONFIRMED, WRONG, ENTROPY = 1, 2, 3, 4  # columns of a curve row (after the tick, 0)


def curve_scores(curve: Sequence[Sequence[float]], wrong_cost: float, x_max: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(distances, scores) of a curve's rows, distances made non-decreasing (a row's distance never
    falls in a run, the running maximum guards the step function against a malformed one) and, with
    ``x_max``, at most x_max (module doc)."""
    a = np.asarray(curve, dtype=float).reshape(-1, 5)
    d = np.maximum.accumulate(a[:, DISTANCE]) if len(a) else a[:, DISTANCE]
    if x_max is not None:
        d = np.minimum(d, x_max)
    return d, a[:, CONFIRMED] - wrong_cost * a[:, WRONG]


def step_values(d: np.ndarray, s: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The step function of (d, s) at each grid point (module doc); nan for an empty curve."""
    if d.size == 0:
        return np.full(len(grid), math.nan)
    i = np.searchsorted(d, grid, side="right") - 1
    return s[np.clip(i, 0, None)]


def curve_area(curve: Sequence[Sequence[float]], wrong_cost: float, x_max: float | None) -> float:
    """The curve's mean score over [0, x_max] (module doc), exact for the step function; nan without
    rows or without a positive extent."""
    d, s = curve_scores(curve, wrong_cost, x_max)
    if d.size == 0 or x_max is None or not x_max > 0:
        return math.nan
    # breakpoints inside (0, x_max): the value on [edge_i, edge_i+1) is the step function at edge_i
    inner = d[(d > 0) & (d < x_max)]
    edges = np.concatenate([[0.0], inner, [x_max]])
    vals = step_values(d, s, edges[:-1])
    return float(np.sum(vals * np.diff(edges)) / x_max)


def curve_extent(result: Mapping[str, Any]) -> float | None:
    """X of a run's area: its distance budget, else the distance of its curve's last row."""
    budget = result.get("budget") or {}
    if isinstance(budget, Mapping) and budget.get("distance"):
        return float(budget["distance"])
    curve = result.get("curve") or []
    return float(curve[-1][DISTANCE]) if curve else None


def mean_curve(curves: Sequence[tuple[Sequence[Sequence[float]], float]], grid: np.ndarray,
               level: float = 0.95) -> dict[str, np.ndarray]:
    """Pointwise mean of the runs' score curves on ``grid`` (team distance, m, read against its last
    point as the budget) with a ``level`` band:
    mean ± t_{(1+level)/2, n−1} · sd / √n (Student's t over the runs at each point; the band is the
    mean's interval, not the runs' spread). ``curves`` are (curve, wrong_cost) pairs; runs without
    rows are left out. Returns ``n``, ``mean``, ``lo``, ``hi`` (lo = hi = mean with one run)."""
    from scipy.stats import t as student

    vals = [step_values(*curve_scores(c, w, float(grid[-1]) if len(grid) else None), grid)
            for c, w in curves if len(c)]
    if not vals:
        nan = np.full(len(grid), math.nan)
        return {"n": np.array(0), "mean": nan, "lo": nan, "hi": nan}
    v = np.vstack(vals)
    n = v.shape[0]
    mean = v.mean(axis=0)
    if n < 2:
        return {"n": np.array(n), "mean": mean, "lo": mean.copy(), "hi": mean.copy()}
    half = float(student.ppf((1 + level) / 2, n - 1)) * v.std(axis=0, ddof=1) / math.sqrt(n)
    return {"n": np.array(n), "mean": mean, "lo": mean - half, "hi": mean + half}

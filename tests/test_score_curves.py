"""The score of a budget mission across a sweep: curves against team distance (step function, area,
mean with its band), Holm's correction, the score as the sweep's metric with η beside it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hysense.launch.curves import curve_area, curve_extent, mean_curve, step_values
from hysense.launch.stats import RunRow, holm, row_from_result, summarize


def test_the_step_function_holds_each_rows_score_until_the_next() -> None:
    d = np.array([0.0, 2.0, 5.0])
    s = np.array([0.0, 1.0, 3.0])
    grid = np.array([0.0, 1.9, 2.0, 4.99, 5.0, 9.0])
    assert list(step_values(d, s, grid)) == [0.0, 0.0, 1.0, 1.0, 3.0, 3.0]
    assert list(step_values(np.array([1.0]), np.array([2.0]), np.array([0.0]))) == [2.0]  # before the first row


def test_curve_area_is_the_mean_score_over_the_budget_by_hand() -> None:
    # rows [tick, distance, confirmed, wrong, entropy]; wrong_cost 0.5
    curve = [[0, 0.0, 0, 0, 9.0], [5, 2.0, 1, 0, 8.0], [9, 5.0, 2, 1, 7.0], [12, 8.0, 3, 1, 6.0]]
    # score 0 on [0, 2), 1 on [2, 5), 1.5 on [5, 8), 2.5 on [8, 10]: (0·2 + 1·3 + 1.5·3 + 2.5·2) / 10
    assert curve_area(curve, 0.5, 10.0) == pytest.approx(1.25)
    assert curve_area(curve, 0.5, 4.0) == pytest.approx((0 * 2 + 1 * 2) / 4)
    # a run that ended a little past its budget (7.9 m): its last row counts at the budget
    assert curve_area(curve, 0.5, 7.9) == pytest.approx((0 * 2 + 1 * 3 + 1.5 * 2.9) / 7.9)
    end = mean_curve([(curve, 0.5)], np.array([0.0, 7.9]))
    assert list(end["mean"]) == [0.0, 2.5]
    assert math.isnan(curve_area([], 1.0, 10.0)) and math.isnan(curve_area(curve, 1.0, None))
    assert curve_extent({"budget": {"distance": 150.0}, "curve": curve}) == 150.0
    assert curve_extent({"budget": {"distance": None, "time": 60.0}, "curve": curve}) == 8.0


def test_the_mean_curve_and_its_band_against_numpy_and_students_t() -> None:
    from scipy.stats import t

    rng = np.random.default_rng(3)
    grid = np.linspace(0, 10, 11)
    curves = []
    for _ in range(6):
        d = np.sort(rng.uniform(0, 10, 4))
        c = np.cumsum(rng.integers(0, 2, 4))
        curves.append(([[k, float(d[k]), int(c[k]), 0, 0.0] for k in range(4)], 1.0))
    m = mean_curve(curves, grid)
    vals = np.vstack([step_values(np.array([r[1] for r in cv]), np.array([float(r[2]) for r in cv]), grid)
                      for cv, _ in curves])
    np.testing.assert_allclose(m["mean"], vals.mean(axis=0))
    half = t.ppf(0.975, 5) * vals.std(axis=0, ddof=1) / math.sqrt(6)
    np.testing.assert_allclose(m["hi"] - m["mean"], half)
    np.testing.assert_allclose(m["mean"] - m["lo"], half)
    one = mean_curve(curves[:1], grid)
    np.testing.assert_array_equal(one["lo"], one["mean"])


def test_holm_step_down_by_hand() -> None:
    p = {"a": 0.01, "b": 0.04, "c": 0.03, "base": None}
    # sorted 0.01, 0.03, 0.04 of m = 3: 0.03, max(0.03, 0.06) = 0.06, max(0.06, 0.04) = 0.06
    assert holm(p) == {"a": pytest.approx(0.03), "b": pytest.approx(0.06), "c": pytest.approx(0.06), "base": None}
    assert holm({"a": 0.6, "b": 0.7}) == {"a": 1.0, "b": 1.0}  # capped at 1
    assert holm({"a": 0.02}) == {"a": 0.02}  # one comparison: nothing to correct


def _rows(cond: str, scores: list[float], etas: list[float]) -> list[RunRow]:
    return [RunRow(cond, i, "ok", eta=e, score=s, confirmed=int(s), distance=100.0, sim_time=60.0)
            for i, (s, e) in enumerate(zip(scores, etas, strict=True))]


def test_a_score_summary_takes_ratios_and_p_of_the_score_and_keeps_eta_beside_it() -> None:
    base = [8.0, 9.0, 7.0, 10.0, 8.0, 9.0, 8.0, 7.0]
    rows = (_rows("greedy-capped", base, [0.05] * 8) + _rows("ours", [1.5 * b for b in base], [0.04] * 8)
            + _rows("twin", base, [0.06 + 0.001 * i for i in range(8)]))
    s = summarize(rows, baseline="greedy-capped", metric="score", n_boot=500)
    assert s["metric"] == "score" and s["baseline"] == "greedy-capped"
    assert s["ratios"]["ours"] == pytest.approx(1.5) and s["ratio_ci"]["ours"] == pytest.approx([1.5, 1.5])
    assert s["p_values"]["ours"] == pytest.approx(2 / 256) and s["p_values"]["twin"] == 1.0
    assert s["p_holm"]["ours"] == pytest.approx(2 * 2 / 256) and s["p_holm"]["twin"] == 1.0
    assert "Holm" in s["p_correction"] and "2 paired" in s["p_correction"]
    c = s["conditions"]["ours"]
    assert c["score_mean"] == pytest.approx(1.5 * np.mean(base)) and c["eta_mean"] == pytest.approx(0.04)
    assert s["eta"]["ratios"]["ours"] == pytest.approx(0.8)  # η's own ratio stands beside
    assert s["eta"]["p_values"]["twin"] == pytest.approx(2 / 256)
    with pytest.raises(ValueError, match="metric"):
        summarize(rows, metric="W1")


def test_row_from_result_reads_the_score_and_the_curve_area() -> None:
    res = {"completed": True, "eta": 0.05, "score": 2.5, "distance": 10.0, "sim_time": 20.0, "wall_time": 9.0,
           "confirmed": 3, "wrong": 1, "wrong_cost": 0.5,
           "budget": {"distance": 10.0, "time": None},
           "curve": [[0, 0.0, 0, 0, 9.0], [5, 2.0, 1, 0, 8.0], [9, 5.0, 2, 1, 7.0], [12, 8.0, 3, 1, 6.0]]}
    r = row_from_result("c", 1, res, 0)
    assert (r.score, r.confirmed, r.curve_area) == (2.5, 3, pytest.approx(1.25))
    assert row_from_result("c", 1, {"eta": 0.1}, 0).score is None
    back = RunRow.from_csv({k: "" if v is None else str(v) for k, v in r.to_csv().items()})
    assert back == r
    json.dumps(r.to_csv())

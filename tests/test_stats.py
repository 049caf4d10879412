"""The sweep's statistics on synthetic inputs: bootstrap coverage, Wilcoxon, ratios, the table."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hysense.launch.stats import (
    RunRow,
    bootstrap_ci,
    bootstrap_ratio_ci,
    condition_stats,
    eta_ratio,
    json_safe,
    paired_wilcoxon,
    render_table,
    row_from_result,
    summarize,
)


def test_bootstrap_ci_covers_the_true_mean_at_about_the_nominal_rate() -> None:
    rng = np.random.default_rng(12345)
    reps, n, mu = 400, 30, 0.04
    hits = 0
    for i in range(reps):
        x = rng.normal(mu, 0.01, size=n)
        lo, hi = bootstrap_ci(x, level=0.95, n_boot=2000, seed=i)
        assert lo <= x.mean() <= hi
        hits += lo <= mu <= hi
    coverage = hits / reps
    # the percentile bootstrap slightly under-covers at n = 30 (about 0.93–0.94); 400 reps: sd ≈ 0.012
    assert 0.89 <= coverage <= 0.985, coverage


def test_bootstrap_ci_narrows_with_more_data_and_handles_tiny_samples() -> None:
    rng = np.random.default_rng(1)
    small = bootstrap_ci(rng.normal(0, 1, 10))
    large = bootstrap_ci(rng.normal(0, 1, 1000))
    assert (large[1] - large[0]) < 0.5 * (small[1] - small[0])
    assert bootstrap_ci([0.5]) == (0.5, 0.5)
    lo, hi = bootstrap_ci([])
    assert math.isnan(lo) and math.isnan(hi)
    assert bootstrap_ci([1.0, 2.0, float("nan")], seed=3) == bootstrap_ci([1.0, 2.0], seed=3)


def test_ratio_ci_keeps_the_pairing() -> None:
    rng = np.random.default_rng(5)
    b = rng.uniform(0.01, 0.04, 10)  # seeds differ a lot ...
    lo, hi = bootstrap_ratio_ci(2.5 * b, b)  # ... but every pair has the same ratio
    assert lo == pytest.approx(2.5) and hi == pytest.approx(2.5)
    a = 2.0 * b * rng.lognormal(0, 0.2, 10)
    lo, hi = bootstrap_ratio_ci(a, b, n_boot=4000)
    assert lo < a.mean() / b.mean() < hi and 1.3 < lo and hi < 3.0
    # unpaired (independently shuffled) resampling would be wider: the pairing matters
    lo_u, hi_u = bootstrap_ratio_ci(a, rng.permutation(b), n_boot=4000)
    assert (hi_u - lo_u) > (hi - lo)
    assert all(math.isnan(v) for v in bootstrap_ratio_ci([], []))
    assert all(math.isnan(v) for v in bootstrap_ratio_ci([1.0, 2.0], [0.0, 0.0]))


def test_ratio_ci_covers_the_true_ratio_at_about_the_nominal_rate() -> None:
    rng = np.random.default_rng(2024)
    reps, n, hits = 300, 30, 0
    for i in range(reps):
        b = rng.normal(0.02, 0.005, n)
        a = 2.0 * b + rng.normal(0, 0.006, n)  # E[a] / E[b] = 2
        lo, hi = bootstrap_ratio_ci(a, b, n_boot=1000, seed=i)
        hits += lo <= 2.0 <= hi
    assert 0.88 <= hits / reps <= 0.99


def test_wilcoxon_small_for_a_consistent_shift_large_for_none() -> None:
    rng = np.random.default_rng(7)
    b = rng.normal(0.02, 0.005, 10)
    a = b + 0.02 + rng.normal(0, 0.002, 10)  # every pair shifted up
    p_shift = paired_wilcoxon(a, b)
    assert p_shift is not None and p_shift < 0.01
    # exact two-sided p for 10 positive differences is 2 / 2^10
    assert p_shift == pytest.approx(2 / 1024)
    # differences symmetric about zero: no evidence at all
    d = np.array([-5, -4, -3, -2, -1, 1, 2, 3, 4, 5], dtype=float) * 1e-3
    p_none = paired_wilcoxon(b + d, b)
    assert p_none is not None and p_none > 0.9


def test_wilcoxon_rejects_at_about_alpha_under_the_null() -> None:
    rng = np.random.default_rng(99)
    reps = 400
    rejections = sum(paired_wilcoxon(rng.normal(0, 1, 12), rng.normal(0, 1, 12)) < 0.05 for _ in range(reps))
    assert 0.01 <= rejections / reps <= 0.10


def test_wilcoxon_edge_cases() -> None:
    assert paired_wilcoxon([0.1, 0.2, 0.3], [0.1, 0.2, 0.3]) == 1.0  # every difference zero
    assert paired_wilcoxon([0.1], [0.2]) is None  # n < 2
    assert paired_wilcoxon([], []) is None
    assert paired_wilcoxon([0.1, float("nan")], [0.0, 0.0]) is None  # one finite pair left
    p = paired_wilcoxon([0.1, 0.0, 0.0], [0.0, 0.0, 0.0])  # one non-zero difference
    assert p is not None and 0.0 <= p <= 1.0
    with pytest.raises(ValueError):
        paired_wilcoxon([1.0, 2.0], [1.0])


def _rows(condition: str, etas: list[float], status: str = "ok", **kw) -> list[RunRow]:
    return [
        RunRow(
            condition=condition,
            seed=i,
            status=status,
            eta=e,
            W1=6,
            distance=6 / e if e else 0.0,
            sim_time=100.0 + i,
            **kw,
        )
        for i, e in enumerate(etas)
    ]


def test_ratios_and_p_values_against_the_baseline() -> None:
    base = [0.020, 0.018, 0.022, 0.019, 0.021, 0.020, 0.017, 0.023, 0.020, 0.020]
    info = [e * 2.5 for e in base]
    same = list(base)
    rows = _rows("random-assignment", base) + _rows("info-known", info) + _rows("twin", same)
    s = summarize(rows, n_boot=2000)
    assert s["ratios"]["info-known"] == pytest.approx(2.5)
    assert s["ratios"]["random-assignment"] == pytest.approx(1.0)
    assert s["ratios"]["twin"] == pytest.approx(1.0)
    assert s["p_values"]["random-assignment"] is None
    assert s["p_values"]["info-known"] == pytest.approx(2 / 1024)
    assert s["p_values"]["twin"] == 1.0
    assert s["ratio_ci"]["random-assignment"] is None
    assert s["ratio_ci"]["info-known"] == pytest.approx([2.5, 2.5])
    c = s["conditions"]["info-known"]
    assert c["n"] == 10 and c["errors"] == 0
    assert c["eta_mean"] == pytest.approx(np.mean(info))
    assert c["eta_std"] == pytest.approx(np.std(info, ddof=1))
    assert c["eta_ci"][0] < c["eta_mean"] < c["eta_ci"][1]
    assert c["distance_mean"] == pytest.approx(np.mean([6 / e for e in info]))
    assert c["sim_time_mean"] == pytest.approx(104.5)
    assert eta_ratio(0.04, 0.0) is None
    assert eta_ratio(float("nan"), 0.02) is None


def test_pairing_uses_only_seeds_both_conditions_scored() -> None:
    base = _rows("random-assignment", [0.02] * 6)
    info = _rows("info-known", [0.05] * 6)
    # seed 5 of info-known crashed: an error row, left out of the statistics and of the pairing
    info[5] = RunRow(condition="info-known", seed=5, status="error", exit_code=2, reason="bad input")
    s = summarize(base + info, n_boot=500)
    c = s["conditions"]["info-known"]
    assert c["n"] == 5 and c["errors"] == 1
    assert c["eta_mean"] == pytest.approx(0.05)
    # exact two-sided p for 5 positive differences
    assert s["p_values"]["info-known"] == pytest.approx(2 / 32)
    assert s["errors"] == [{"condition": "info-known", "seed": 5, "exit_code": 2, "reason": "bad input"}]


def test_failed_runs_count_for_eta_but_not_for_success() -> None:
    rows = _rows("c", [0.04, 0.03]) + [
        RunRow("c", 7, "failed", eta=0.01, W1=2, wrong=1, collisions=2, distance=200.0, sim_time=900.0)
    ]
    c = condition_stats(rows, n_boot=500)
    assert c["n"] == 3
    assert c["success"] == pytest.approx(2 / 3)
    assert c["eta_mean"] == pytest.approx((0.04 + 0.03 + 0.01) / 3)
    assert c["wrong"] == 1 and c["collisions"] == 2


def test_missing_baseline_gives_no_ratio_and_no_p() -> None:
    s = summarize(_rows("info-known", [0.04, 0.05, 0.06]), n_boot=200)
    assert s["ratios"] == {"info-known": None} and s["p_values"] == {"info-known": None}


def test_row_from_result_reads_the_launchers_result() -> None:
    result = {
        "completed": False,
        "eta": 0.0123,
        "W1": 4,
        "W0": 0,
        "classified": 5,
        "wrong": 1,
        "collisions": 0,
        "distance": 325.2,
        "sim_time": 900.0,
        "wall_time": 81.5,
        "reason": "the time limit passed",
        "coverage": 0.62,
    }
    r = row_from_result("info-known", 3, result, exit_code=1, run_dir="x/s3")
    assert r.coverage == 0.62 and row_from_result("c", 0, {}, 0).coverage is None
    assert r.status == "failed" and not r.success and r.scored
    assert (r.eta, r.W1, r.wrong, r.distance, r.exit_code) == (0.0123, 4, 1, 325.2, 1)
    assert row_from_result("c", 0, dict(result, completed=True), 0).success
    back = RunRow.from_csv({k: str(v) for k, v in r.to_csv().items()})
    assert back == r


def test_summary_is_json_safe_and_the_table_renders() -> None:
    base = [0.020, 0.018, 0.022, 0.019]
    rows = (
        _rows("info-known", [e * 2.2 for e in base])
        + _rows("random-assignment", base)
        + [RunRow("info-unknown", 0, "error", exit_code=2, reason="crash")]
    )
    s = json_safe(summarize(rows, conditions=["info-known", "info-unknown", "random-assignment"], n_boot=500))
    text = json.dumps(s, allow_nan=False)  # no NaN anywhere
    assert json.loads(text)["conditions"]["info-unknown"]["eta_mean"] is None
    table = render_table(s)
    lines = table.strip().splitlines()
    assert len(lines) == 2 + 3
    assert lines[0].startswith("| condition |") and "paper η" in lines[0]
    info = next(ln for ln in lines if ln.startswith("| info-known "))
    cells = [c.strip() for c in info.strip("|").split("|")]
    assert cells[1] == "4"
    assert cells[4] == "2.20 [2.20, 2.20]"  # our ratio, with its paired interval (exact ratio: no spread)
    assert cells[6] == "0.043" and cells[7] == "2.15"  # the paper's η and ratio
    assert cells[8] == "100%"
    unknown = next(ln for ln in lines if ln.startswith("| info-unknown "))
    assert "0 (+1 error)" in unknown and "0.038" in unknown

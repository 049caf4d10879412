"""Statistics of a sweep (Table I, docs/RESULTS.md). Pure functions, no processes.

One row per (condition, seed) run. A run that reached the goal is a success; a run that hit the time
limit (or failed otherwise after it was scored) is a failure whose η still counts, with W at the end
(the paper's protocol); a run that produced no result (bad input, a crash of the launcher) is an *error* row:
it is reported and counted, but it has no η and is left out of every statistic.

Per condition: mean, standard deviation and 95 % percentile-bootstrap interval of η (30) and of the
score (confirmed − wrong_cost · wrong, launch/score.py), success rate, collisions, wrongly classified
targets, mean distance D and sim time, and the area under the score curve (launch/curves.py). The
*metric* of a sweep is the score for a budget mission (``mission.stop = "budget"``) and η otherwise.
Against the baseline (``--baseline``, default ``random-assignment``): the ratio of the metric's means,
and the p-value of a paired two-sided Wilcoxon signed-rank test over the seeds both conditions have
(``scipy.stats.wilcoxon``), raw and Holm-corrected over the comparisons against the baseline (one per
other condition swept). With the score as the metric, η's ratios and p-values stand beside it.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

BASELINE = "random-assignment"

# The paper's Table I (§VI, 10 runs each): η by condition. Its row 3, "random search …
# the expected information value was not considered", is the paper's method with V taken out: info-flat.
PAPER_TABLE1: dict[str, float] = {"info-known": 0.043, "info-unknown": 0.038, "info-flat": 0.020}
PAPER_ROW3 = "info-flat"

STATUSES = ("ok", "failed", "error")


@dataclasses.dataclass(frozen=True)
class RunRow:
    """One run of a sweep: the columns of ``runs.csv``."""

    condition: str
    seed: int
    status: str  # "ok" (goal reached), "failed" (scored, goal not reached), "error" (no result)
    eta: float = math.nan
    W1: int = 0
    W0: int = 0
    classified: int = 0
    wrong: int = 0
    collisions: int = 0
    distance: float = math.nan
    sim_time: float = math.nan
    wall_time: float = math.nan
    coverage: float | None = None  # share of the free workspace the wide FOV saw by the end
    score: float | None = None  # confirmed − wrong_cost · wrong at the mission's end (None: not scored)
    confirmed: int = 0
    curve_area: float | None = None  # the score averaged over the distance axis [0, the budget] (launch/curves.py)
    exit_code: int | None = None
    reason: str = ""
    run_dir: str = ""

    @property
    def success(self) -> bool:
        return self.status == "ok"

    @property
    def scored(self) -> bool:
        return self.status != "error"

    def to_csv(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["success"] = self.success
        return {k: d[k] for k in CSV_COLUMNS}

    @classmethod
    def from_csv(cls, d: Mapping[str, str]) -> RunRow:
        def num(key: str) -> float:
            v = d.get(key, "")
            return float(v) if v not in ("", None) else math.nan

        def opt(key: str) -> float | None:
            v = d.get(key, "")
            return float(v) if v not in ("", None, "None") else None

        def integer(key: str) -> int:
            v = d.get(key, "")
            return int(float(v)) if v not in ("", None) else 0

        code = d.get("exit_code", "")
        return cls(
            condition=d["condition"],
            seed=int(d["seed"]),
            status=d["status"],
            eta=num("eta"),
            W1=integer("W1"),
            W0=integer("W0"),
            classified=integer("classified"),
            wrong=integer("wrong"),
            collisions=integer("collisions"),
            distance=num("distance"),
            sim_time=num("sim_time"),
            wall_time=num("wall_time"),
            coverage=float(d["coverage"]) if d.get("coverage") not in ("", None) else None,
            score=opt("score"),
            confirmed=integer("confirmed"),
            curve_area=opt("curve_area"),
            exit_code=int(code) if code not in ("", None) else None,
            reason=d.get("reason", ""),
            run_dir=d.get("run_dir", ""),
        )


CSV_COLUMNS = (
    "condition",
    "seed",
    "status",
    "success",
    "eta",
    "score",
    "confirmed",
    "curve_area",
    "W1",
    "W0",
    "classified",
    "wrong",
    "collisions",
    "distance",
    "sim_time",
    "wall_time",
    "coverage",
    "exit_code",
    "reason",
    "run_dir",
)


def row_from_result(
    condition: str, seed: int, result: Mapping[str, Any], exit_code: int | None, run_dir: str = ""
) -> RunRow:
    """A row from a run's ``result.json`` (written by ``hysense run``, see ``launch.result.build_result``)."""
    from hysense.launch.curves import curve_area, curve_extent

    collisions = result.get("collisions")
    sc = result.get("score")
    curve = result.get("curve") or []
    area = curve_area(curve, float(result.get("wrong_cost", 1.0)), curve_extent(result)) if curve else math.nan
    area_v = area if math.isfinite(area) else None
    return RunRow(
        condition=condition,
        seed=seed,
        status="ok" if result.get("completed") else "failed",
        eta=float(result.get("eta", math.nan)),
        W1=int(result.get("W1", 0)),
        W0=int(result.get("W0", 0)),
        classified=int(result.get("classified", 0)),
        wrong=int(result.get("wrong", 0)),
        collisions=int(collisions) if collisions is not None else 0,
        distance=float(result.get("distance", math.nan)),
        sim_time=float(result.get("sim_time", math.nan)),
        wall_time=float(result.get("wall_time", math.nan)),
        coverage=float(result["coverage"]) if result.get("coverage") is not None else None,
        score=float(sc) if sc is not None else None,
        confirmed=int(result.get("confirmed") or 0),
        curve_area=area_v,
        exit_code=exit_code,
        reason=str(result.get("reason", "")),
        run_dir=run_dir,
    )


# ------------------------------------------------------------------------------ statistics


def bootstrap_ci(
    x: Sequence[float] | np.ndarray, level: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``x``: resample x with replacement ``n_boot``
    times and take the (1 − level)/2 and (1 + level)/2 quantiles of the resampled means.

    Deterministic for a given ``seed``. An empty sample gives (nan, nan); one value v gives (v, v).
    """
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return (math.nan, math.nan)
    if a.size == 1:
        return (float(a[0]), float(a[0]))
    rng = np.random.default_rng(seed)
    means = a[rng.integers(0, a.size, size=(n_boot, a.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def bootstrap_ratio_ci(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    level: float = 0.95,
    n_boot: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(a) / mean(b) for paired samples (the seeds are resampled
    together, so that the pairing is kept). Pairs with a non-finite member are dropped; resamples
    whose mean(b) is 0 are left out. (nan, nan) with no pair or when mean(b) is 0 in every resample."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.shape} vs {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if x.size == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    den = y[idx].mean(axis=1)
    ok = den != 0
    if not ok.any():
        return (math.nan, math.nan)
    r = x[idx].mean(axis=1)[ok] / den[ok]
    lo, hi = np.quantile(r, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def paired_wilcoxon(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float | None:
    """Two-sided p-value of the Wilcoxon signed-rank test of the paired differences a − b.

    Pairs with a non-finite member are dropped. Zero differences are dropped before ranking
    (Wilcoxon's own treatment, scipy's ``zero_method="wilcox"``). Fewer than two pairs: None (no
    test). Every difference zero: 1.0 (no evidence of any difference).
    """
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.shape} vs {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = x[keep] - y[keep]
    if d.size < 2:
        return None
    if not np.any(d != 0):
        return 1.0
    from scipy.stats import wilcoxon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # one non-zero difference: scipy divides 0 by 0
        p = float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)
    return p if math.isfinite(p) else 1.0


def _mean(v: Iterable[float]) -> float:
    a = np.asarray(list(v), dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def condition_stats(rows: Sequence[RunRow], n_boot: int = 10_000) -> dict[str, Any]:
    """Statistics of one condition's rows (error rows are counted in ``errors`` and nothing else).

    ``collisions`` and ``wrong`` are totals over the condition's runs; ``success`` is the fraction
    of scored runs that reached the goal.
    """
    scored = [r for r in rows if r.scored]
    eta = np.array([r.eta for r in scored], dtype=float)
    eta = eta[np.isfinite(eta)]
    sc = np.array([r.score for r in scored if r.score is not None], dtype=float)
    area = np.array([r.curve_area for r in scored if r.curve_area is not None], dtype=float)
    n = len(scored)
    return {
        "n": n,
        "errors": len(rows) - n,
        "eta_mean": float(eta.mean()) if eta.size else math.nan,
        "eta_std": float(eta.std(ddof=1)) if eta.size >= 2 else (0.0 if eta.size == 1 else math.nan),
        "eta_ci": list(bootstrap_ci(eta, n_boot=n_boot)),
        "score_mean": float(sc.mean()) if sc.size else math.nan,
        "score_std": float(sc.std(ddof=1)) if sc.size >= 2 else (0.0 if sc.size == 1 else math.nan),
        "score_ci": list(bootstrap_ci(sc, n_boot=n_boot)),
        "confirmed_mean": _mean(r.confirmed for r in scored if r.score is not None),
        "wrong_mean": _mean(r.wrong for r in scored if r.score is not None),
        "curve_area_mean": float(area.mean()) if area.size else math.nan,
        "curve_area_ci": list(bootstrap_ci(area, n_boot=n_boot)),
        "success": (sum(r.success for r in scored) / n) if n else math.nan,
        "collisions": int(sum(r.collisions for r in scored)),
        "wrong": int(sum(r.wrong for r in scored)),
        "W1_mean": _mean(r.W1 for r in scored),
        "distance_mean": _mean(r.distance for r in scored),
        "sim_time_mean": _mean(r.sim_time for r in scored),
        "wall_time_mean": _mean(r.wall_time for r in scored),
        "coverage_mean": _mean(r.coverage for r in scored if r.coverage is not None),
    }


def eta_ratio(eta_mean: float, baseline_mean: float) -> float | None:
    """Mean η over the baseline's mean η; None when the baseline's mean is 0 or unknown."""
    if not (math.isfinite(eta_mean) and math.isfinite(baseline_mean)) or baseline_mean == 0:
        return None
    return eta_mean / baseline_mean


def paired_values(
    rows: Sequence[RunRow], condition: str, baseline: str, metric: str = "eta"
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Seeds both conditions scored, with their values of ``metric`` (a RunRow field) in seed order."""
    def val(r: RunRow) -> float:
        v = getattr(r, metric)
        return math.nan if v is None else float(v)

    a = {r.seed: val(r) for r in rows if r.condition == condition and r.scored}
    b = {r.seed: val(r) for r in rows if r.condition == baseline and r.scored}
    seeds = sorted(set(a) & set(b))
    return seeds, np.array([a[s] for s in seeds], dtype=float), np.array([b[s] for s in seeds], dtype=float)


def paired_etas(
    rows: Sequence[RunRow], condition: str, baseline: str
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Seeds both conditions scored, with their η values in seed order."""
    return paired_values(rows, condition, baseline, "eta")


def holm(p: Mapping[str, float | None]) -> dict[str, float | None]:
    """Holm's step-down correction of a family of p-values (None: no test, left out of the family):
    sorted ascending, the i-th (from 0) of m becomes max over j ≤ i of min(1, (m − j) · p_(j))."""
    tested = sorted((v, k) for k, v in p.items() if v is not None)
    m = len(tested)
    out: dict[str, float | None] = {k: None for k in p}
    run = 0.0
    for i, (v, k) in enumerate(tested):
        run = max(run, min(1.0, (m - i) * v))
        out[k] = run
    return out


def comparisons(rows: Sequence[RunRow], names: Sequence[str], baseline: str, metric: str,
                means: Mapping[str, float], n_boot: int) -> dict[str, Any]:
    """Ratios of means over the baseline's, their paired bootstrap intervals, raw and Holm-corrected
    Wilcoxon p-values, for one metric (a RunRow field)."""
    have_base = baseline in means
    base_mean = means[baseline] if have_base else math.nan
    ratios: dict[str, float | None] = {}
    ratio_ci: dict[str, list[float] | None] = {}
    p_values: dict[str, float | None] = {}
    for c in names:
        ratios[c] = eta_ratio(means[c], base_mean) if have_base else None
        if c == baseline or not have_base:
            p_values[c] = None
            ratio_ci[c] = None
        else:
            _, a, b = paired_values(rows, c, baseline, metric)
            p_values[c] = paired_wilcoxon(a, b)
            ratio_ci[c] = list(bootstrap_ratio_ci(a, b, n_boot=n_boot))
    return {"ratios": ratios, "ratio_ci": ratio_ci, "p_values": p_values, "p_holm": holm(p_values)}


def summarize(
    rows: Sequence[RunRow],
    baseline: str = BASELINE,
    conditions: Sequence[str] | None = None,
    n_boot: int = 10_000,
    metric: str = "eta",
) -> dict[str, Any]:
    """``summary.json``: ``metric`` ("eta" or "score"), ``conditions`` (name → statistics), ``ratios``
    (name → the metric's mean over the baseline's), ``ratio_ci`` (its 95 % paired bootstrap interval over
    the seeds both have), ``p_values`` (name → paired Wilcoxon p against the baseline) and ``p_holm``
    (the same, Holm-corrected over the comparisons made; ``p_correction`` says so). With the score as
    the metric, ``eta`` holds η's ratios and p-values. Ratios, intervals and p are None for the baseline
    itself and for a missing baseline; p is None with fewer than two paired seeds."""
    if metric not in ("eta", "score"):
        raise ValueError(f"metric: expected eta or score, got {metric!r}")
    names = list(conditions) if conditions is not None else list(dict.fromkeys(r.condition for r in rows))
    stats = {c: condition_stats([r for r in rows if r.condition == c], n_boot=n_boot) for c in names}
    main = comparisons(rows, names, baseline, metric, {c: stats[c][f"{metric}_mean"] for c in names}, n_boot)
    m = sum(1 for v in main["p_values"].values() if v is not None)
    out: dict[str, Any] = {
        "metric": metric,
        "baseline": baseline,
        "conditions": stats,
        **main,
        "p_correction": f"Holm over the {m} paired comparison(s) against {baseline}" if m else None,
    }
    if metric == "score":
        out["eta"] = comparisons(rows, names, baseline, "eta", {c: stats[c]["eta_mean"] for c in names}, n_boot)
    out["errors"] = [
        {"condition": r.condition, "seed": r.seed, "exit_code": r.exit_code, "reason": r.reason}
        for r in rows
        if not r.scored
    ]
    return out


def json_safe(x: Any) -> Any:
    """NaN and ±inf → None, recursively (JSON has no NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return json_safe(x.item())
    return x


# ------------------------------------------------------------------------------ the table


def _f(x: float | None, digits: int = 4) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _p(p: float | None) -> str:
    if p is None:
        return "–"
    return f"{p:.2g}" if p >= 0.001 else f"{p:.1e}"


def _ratio_cell(r: float | None, ci: Sequence[float | None] | None) -> str:
    txt = _f(r, 2)
    if ci and ci[0] is not None and ci[1] is not None and math.isfinite(ci[0]) and math.isfinite(ci[1]):
        txt += f" [{ci[0]:.2f}, {ci[1]:.2f}]"
    return txt


def render_table(summary: Mapping[str, Any], paper: Mapping[str, float] = PAPER_TABLE1) -> str:
    """``table.md``: one row per condition, our η beside the paper's, and the ratios over the baseline."""
    base = summary.get("baseline", BASELINE)
    paper_base = paper.get(PAPER_ROW3)  # the paper's ratios are over its own row 3, whatever our baseline
    lines = [
        f"| condition | n | η mean ± sd | η 95% CI | ratio over {base} [95% CI] | p (Wilcoxon) | paper η "
        "| paper ratio over its row 3 | success | collisions | wrong | D mean (m) | sim time mean (s) "
        "| covered at the end |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["conditions"].items():
        ci = s.get("eta_ci") or [None, None]
        pe = paper.get(name)
        pr = pe / paper_base if pe is not None and paper_base else None
        succ = s.get("success")
        n = s.get("n", 0)
        errors = s.get("errors", 0)
        ntxt = f"{n}" + (f" (+{errors} error{'s' if errors != 1 else ''})" if errors else "")
        success = "–" if succ is None or not math.isfinite(succ) else f"{100 * succ:.0f}%"
        cells = [
            name,
            ntxt,
            f"{_f(s.get('eta_mean'))} ± {_f(s.get('eta_std'))}",
            f"[{_f(ci[0])}, {_f(ci[1])}]",
            _ratio_cell(summary["ratios"].get(name), (summary.get("ratio_ci") or {}).get(name)),
            _p(summary["p_values"].get(name)),
            _f(pe, 3) if pe is not None else "–",
            _f(pr, 2) if pr is not None else "–",
            success,
            str(s.get("collisions", 0)),
            str(s.get("wrong", 0)),
            _f(s.get("distance_mean"), 1),
            _f(s.get("sim_time_mean"), 1),
            _f(s.get("coverage_mean"), 2),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

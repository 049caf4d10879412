"""What a sweep writes: ``runs.csv``, ``summary.json``, ``table.md`` and ``eta.png`` (η per run and
condition, and the ratios over the baseline); for a budget mission also ``score.png`` (the same for
the score) and ``curve.png`` (each condition's mean score curve against team distance with its 95 %
band, launch/curves.py), the curves in ``summary.json`` under ``curves``."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from launch import stats
from launch.stats import CSV_COLUMNS, RunRow


def plot_eta(rows: Sequence[RunRow], summary: dict[str, Any], path: Path, title: str | None = None,
             metric: str = "eta") -> None:
    """Left: η of every run (filled: goal reached, hollow: failed), one grey line per seed across the
    conditions, each condition's mean with its 95 % bootstrap interval, and the paper's η. Right: the
    ratio of mean η over the baseline's with its paired 95 % interval, each seed's own ratio, and the
    paper's ratio (the comparable figure: absolute η depends on the sensor model and the map)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(summary["conditions"])
    base = summary.get("baseline", stats.BASELINE)
    paper = (summary.get("paper", {}) or {}) if metric == "eta" else {}
    # the ratios of this metric: the summary's own, or η's beside a score summary
    comp = summary if summary.get("metric", "eta") == metric else summary.get(metric, {})
    xs = {c: k for k, c in enumerate(names)}
    others = [c for c in names if c != base]
    two = bool(others) and base in names
    fig, axes = plt.subplots(
        1,
        2 if two else 1,
        figsize=(max(5.0, 1.5 * len(names) + 1.5) * (1.7 if two else 1), 4.2),
        dpi=110,
        squeeze=False,
        gridspec_kw={"width_ratios": [len(names), max(1, len(others))]} if two else None,
    )
    ax = axes[0, 0]
    by_seed: dict[int, dict[str, float]] = {}
    for r in rows:
        if r.scored and r.condition in xs and _finite(getattr(r, metric)):
            by_seed.setdefault(r.seed, {})[r.condition] = getattr(r, metric)
    jitter = {
        sd: float(j)
        for sd, j in zip(sorted(by_seed), np.linspace(-0.1, 0.1, max(1, len(by_seed))), strict=False)
    }
    for sd, vals in by_seed.items():
        pts = sorted((xs[c] + jitter[sd], v) for c, v in vals.items())
        if len(pts) > 1:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.85", lw=0.8, zorder=1)
    for r in rows:
        if r.scored and r.condition in xs and _finite(getattr(r, metric)):
            ax.scatter(
                [xs[r.condition] + jitter.get(r.seed, 0.0)],
                [getattr(r, metric)],
                s=22,
                zorder=3,
                facecolors="C0" if r.success else "none",
                edgecolors="C0",
            )
    for k, c in enumerate(names):
        s = summary["conditions"][c]
        m, ci = s.get(f"{metric}_mean"), s.get(f"{metric}_ci") or [None, None]
        if m is not None and ci[0] is not None:
            ax.errorbar(
                [xs[c] + 0.25],
                [m],
                yerr=[[max(0.0, m - ci[0])], [max(0.0, ci[1] - m)]],
                fmt="s",
                color="k",
                ms=5,
                capsize=4,
                zorder=4,
                label="mean, 95% CI" if k == 0 else None,
            )
        if paper.get(c) is not None:
            ax.scatter(
                [xs[c] + 0.38],
                [paper[c]],
                marker="D",
                color="C3",
                s=30,
                zorder=5,
                label="paper (Table I)" if c == next(n for n in names if paper.get(n) is not None) else None,
            )
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_xlim(-0.5, len(names) - 0.5)
    ax.set_ylabel("η = (W1 − W0) / D  (targets per m)" if metric == "eta"
                  else "score = confirmed − wrong_cost · wrong, at the budget")
    if metric == "eta":
        ax.set_ylim(bottom=0)
    ax.grid(axis="y", alpha=0.3)
    ax.scatter([], [], s=22, facecolors="C0", edgecolors="C0",
               label="run: goal reached" if metric == "eta" else "run: completed")
    ax.scatter([], [], s=22, facecolors="none", edgecolors="C0", label="run: failed")
    ax.legend(fontsize=7, loc="best")
    if two:
        ax2 = axes[0, 1]
        ax2.axhline(1.0, color="0.5", lw=0.8, ls="--")
        base_eta = by_seed_cond(rows, base, metric)
        for k, c in enumerate(others):
            mine = by_seed_cond(rows, c, metric)
            per = [mine[sd] / base_eta[sd] for sd in sorted(set(mine) & set(base_eta)) if base_eta[sd] > 0]
            ax2.scatter(
                k + np.linspace(-0.1, 0.1, max(1, len(per)))[: len(per)],
                per,
                s=14,
                color="C0",
                alpha=0.6,
                zorder=3,
                label="one seed" if k == 0 else None,
            )
            r = (comp.get("ratios") or {}).get(c)
            rci = (comp.get("ratio_ci") or {}).get(c) or [None, None]
            if r is not None and rci[0] is not None:
                ax2.errorbar(
                    [k + 0.25],
                    [r],
                    yerr=[[max(0.0, r - rci[0])], [max(0.0, rci[1] - r)]],  # a point may lie outside
                    fmt="s",
                    color="k",
                    ms=5,
                    capsize=4,
                    zorder=4,
                    label="ratio of means, 95% CI" if k == 0 else None,
                )
            if paper.get(c) is not None and paper.get(base):
                ax2.scatter(
                    [k + 0.38],
                    [paper[c] / paper[base]],
                    marker="D",
                    color="C3",
                    s=30,
                    zorder=5,
                    label="paper" if c == next(n for n in others if paper.get(n) is not None) else None,
                )
        ax2.set_xticks(range(len(others)), others, fontsize=8)
        ax2.set_xlim(-0.5, len(others) - 0.5)
        sym = "η" if metric == "eta" else "score"
        ax2.set_ylabel(f"{sym} / {sym}({base}) on the same seeds")
        ax2.set_ylim(bottom=0)
        ax2.grid(axis="y", alpha=0.3)
        ax2.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


CURVE_POINTS = 201  # grid points of the mean curves on [0, X]


def run_curves(rows: Sequence[RunRow]) -> dict[str, list[tuple[list, float, float | None]]]:
    """Per condition, each scored run's (curve, wrong_cost, extent) from its result.json."""
    from launch.curves import curve_extent

    out: dict[str, list[tuple[list, float, float | None]]] = {}
    for r in rows:
        if not r.scored or not r.run_dir:
            continue
        try:
            res = json.loads((Path(r.run_dir) / "result.json").read_text())
        except (OSError, ValueError):
            continue
        curve = res.get("curve") if isinstance(res, dict) else None
        if curve:
            out.setdefault(r.condition, []).append((curve, float(res.get("wrong_cost", 1.0)), curve_extent(res)))
    return out


def mean_curves(curves: dict[str, list[tuple[list, float, float | None]]], conditions: Sequence[str],
                budget: float | None) -> dict[str, Any]:
    """Each condition's mean score curve on a common grid of team distance [0, X] (X: the distance
    budget, else the longest run's final distance) with its 95 % band and area (launch/curves.py)."""
    import numpy as np

    from launch.curves import mean_curve

    ext = [e for runs in curves.values() for _, _, e in runs if e]
    x = budget if budget else (max(ext) if ext else None)
    if not x:
        return {}
    grid = np.linspace(0.0, x, CURVE_POINTS)
    out: dict[str, Any] = {}
    for c in conditions:
        runs = curves.get(c) or []
        if not runs:
            continue
        m = mean_curve([(cv, w) for cv, w, _ in runs], grid)
        area = float(np.trapezoid(m["mean"], grid) / x) if int(m["n"]) else None
        out[c] = {"n": int(m["n"]), "distance": [round(float(v), 2) for v in grid],
                  "mean": [round(float(v), 4) for v in m["mean"]], "lo": [round(float(v), 4) for v in m["lo"]],
                  "hi": [round(float(v), 4) for v in m["hi"]], "area": area}
    return out


def plot_curves(curves: dict[str, Any], path: Path, title: str | None = None) -> None:
    """Each condition's mean score against team distance, with its 95 % band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 4.6), dpi=110)
    for k, (c, cv) in enumerate(curves.items()):
        colour = f"C{k % 10}"
        ax.plot(cv["distance"], cv["mean"], color=colour, lw=1.5,
                label=f"{c} (n = {cv['n']}, area {cv['area']:.2f})" if cv.get("area") is not None else c)
        ax.fill_between(cv["distance"], cv["lo"], cv["hi"], color=colour, alpha=0.15, lw=0)
    ax.set_xlabel("team distance (m)")
    ax.set_ylabel("score = confirmed − wrong_cost · wrong")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title((title + "\n" if title else "") + "mean over the seeds, 95 % band (Student's t over the runs)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(
    out: Path, rows: Sequence[RunRow], conditions: Sequence[str], meta: dict[str, Any]
) -> dict[str, Any]:
    """runs.csv, summary.json, table.md, eta.png (and score.png, curve.png for a budget mission);
    returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    order = {c: k for k, c in enumerate(conditions)}
    rows = sorted(rows, key=lambda r: (order.get(r.condition, len(order)), r.seed))
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(
                {
                    k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in r.to_csv().items()
                }
            )
    baseline = meta.get("baseline") or stats.BASELINE
    metric = meta.get("metric") or "eta"
    summary = stats.json_safe(stats.summarize(rows, conditions=list(conditions), baseline=baseline, metric=metric))
    # the paper's figures stand beside ours only for its own set-up (scenarios/paper.toml)
    summary["paper"] = dict(stats.PAPER_TABLE1) if meta.get("scenario") == "paper" else {}
    curves = mean_curves(run_curves(rows), list(conditions), meta.get("budget_distance")) \
        if metric == "score" else {}
    summary["curves"] = stats.json_safe(curves)
    summary["meta"] = stats.json_safe(meta)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    (out / "table.md").write_text(render_report_table(summary, meta))
    plot_eta(rows, summary, out / "eta.png", title=meta.get("title"))
    if metric == "score":
        plot_eta(rows, summary, out / "score.png", title=meta.get("title"), metric="score")
        if curves:
            plot_curves(curves, out / "curve.png", title=meta.get("title"))
    return summary


def render_report_table(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    seeds = meta.get("seeds") or []
    score = summary.get("metric") == "score"
    head = [
        f"# Sweep: {meta.get('scenario', '?')}, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per condition)"
        if seeds
        else "# Sweep",
        "",
        f"Command: `{meta.get('command', '')}`",
        "",
    ]
    if score:
        head += [
            "Metric: the score at the budget, confirmed − wrong_cost · wrong (confirmed: MAP class true with "
            "max b ≥ τ; wrong: max b ≥ τ on a wrong class). Ratios are of the means over "
            f"`{summary.get('baseline')}`'s on the same seeds, with 95 % paired bootstrap intervals; p: paired "
            "two-sided Wilcoxon signed-rank test, raw and Holm-corrected over the comparisons against the "
            f"baseline ({summary.get('p_correction') or 'none made'}). Curve area: the mean score over team "
            "distance 0…budget. η = (W1 − W0) / D (30) beside it, with its own ratio and p. Collisions and "
            "wrong are totals; success = the budget was spent (or every target classified) before the time "
            "limit.",
            "",
        ]
    else:
        head += [
            "η = (W1 − W0) / D (30), D the group's total distance; ratio and p (paired two-sided Wilcoxon "
            f"signed-rank) against `{summary.get('baseline')}` on the same seeds; paper: Table I of Lu, Zhang, "
            "Ferrari; success = goal reached; collisions and wrong (classified with a wrong class) are totals.",
            "",
        ]
    errors = summary.get("errors") or []
    tail = []
    if errors:
        tail = ["", f"Error rows (no result, left out of the statistics): {len(errors)}", ""]
        tail += [f"- {e['condition']} seed {e['seed']}: exit {e['exit_code']}: {e['reason']}" for e in errors]
    table = render_score_table(summary) if score else stats.render_table(summary, summary.get("paper",
                                                                                              stats.PAPER_TABLE1))
    return "\n".join(head) + "\n" + table + ("\n".join(tail) + "\n" if tail else "")


def render_score_table(summary: dict[str, Any]) -> str:
    """One row per condition: the score at the budget beside η (a budget mission's table)."""
    f, p, rc = stats._f, stats._p, stats._ratio_cell  # noqa: SLF001 - the table's own cell formats
    base = summary.get("baseline")
    eta = summary.get("eta") or {}
    lines = [
        f"| condition | n | score mean ± sd | score 95% CI | ratio over {base} [95% CI] | p | p (Holm) "
        "| confirmed | wrong | curve area | η mean | η ratio | η p (Holm) | success | collisions | D mean (m) "
        "| sim time mean (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["conditions"].items():
        ci = s.get("score_ci") or [None, None]
        n, errors = s.get("n", 0), s.get("errors", 0)
        succ = s.get("success")
        cells = [
            name,
            f"{n}" + (f" (+{errors} error{'s' if errors != 1 else ''})" if errors else ""),
            f"{f(s.get('score_mean'), 2)} ± {f(s.get('score_std'), 2)}",
            f"[{f(ci[0], 2)}, {f(ci[1], 2)}]",
            rc(summary["ratios"].get(name), (summary.get("ratio_ci") or {}).get(name)),
            p(summary["p_values"].get(name)),
            p((summary.get("p_holm") or {}).get(name)),
            f(s.get("confirmed_mean"), 1),
            f(s.get("wrong_mean"), 1),
            f(s.get("curve_area_mean"), 2),
            f(s.get("eta_mean")),
            f((eta.get("ratios") or {}).get(name), 2),
            p((eta.get("p_holm") or {}).get(name)),
            "–" if succ is None or not math.isfinite(succ) else f"{100 * succ:.0f}%",
            str(s.get("collisions", 0)),
            f(s.get("distance_mean"), 1),
            f(s.get("sim_time_mean"), 1),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def by_seed_cond(rows: Sequence[RunRow], condition: str, metric: str = "eta") -> dict[int, float]:
    return {r.seed: getattr(r, metric) for r in rows
            if r.condition == condition and r.scored and _finite(getattr(r, metric))}


def _finite(v: float | None) -> bool:
    return v is not None and math.isfinite(v)

"""What a sweep writes: ``runs.csv``, ``summary.json``, ``table.md`` and ``eta.png`` (η per run and
condition, and the ratios over the baseline)."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from launch import stats
from launch.stats import CSV_COLUMNS, RunRow


def plot_eta(rows: Sequence[RunRow], summary: dict[str, Any], path: Path, title: str | None = None) -> None:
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
    paper = summary.get("paper", {}) or {}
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
        if r.scored and r.condition in xs and math.isfinite(r.eta):
            by_seed.setdefault(r.seed, {})[r.condition] = r.eta
    jitter = {
        sd: float(j)
        for sd, j in zip(sorted(by_seed), np.linspace(-0.1, 0.1, max(1, len(by_seed))), strict=False)
    }
    for sd, vals in by_seed.items():
        pts = sorted((xs[c] + jitter[sd], v) for c, v in vals.items())
        if len(pts) > 1:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.85", lw=0.8, zorder=1)
    for r in rows:
        if r.scored and r.condition in xs and math.isfinite(r.eta):
            ax.scatter(
                [xs[r.condition] + jitter.get(r.seed, 0.0)],
                [r.eta],
                s=22,
                zorder=3,
                facecolors="C0" if r.success else "none",
                edgecolors="C0",
            )
    for k, c in enumerate(names):
        s = summary["conditions"][c]
        m, ci = s.get("eta_mean"), s.get("eta_ci") or [None, None]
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
    ax.set_ylabel("η = (W1 − W0) / D  (targets per m)")
    ax.set_ylim(bottom=0)
    ax.grid(axis="y", alpha=0.3)
    ax.scatter([], [], s=22, facecolors="C0", edgecolors="C0", label="run: goal reached")
    ax.scatter([], [], s=22, facecolors="none", edgecolors="C0", label="run: failed")
    ax.legend(fontsize=7, loc="best")
    if two:
        ax2 = axes[0, 1]
        ax2.axhline(1.0, color="0.5", lw=0.8, ls="--")
        base_eta = by_seed_cond(rows, base)
        for k, c in enumerate(others):
            mine = by_seed_cond(rows, c)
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
            r = summary.get("ratios", {}).get(c)
            rci = (summary.get("ratio_ci") or {}).get(c) or [None, None]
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
        ax2.set_ylabel(f"η / η({base}) on the same seeds")
        ax2.set_ylim(bottom=0)
        ax2.grid(axis="y", alpha=0.3)
        ax2.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(
    out: Path, rows: Sequence[RunRow], conditions: Sequence[str], meta: dict[str, Any]
) -> dict[str, Any]:
    """runs.csv, summary.json, table.md, eta.png; returns the summary."""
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
    summary = stats.json_safe(stats.summarize(rows, conditions=list(conditions), baseline=baseline))
    # the paper's figures stand beside ours only for its own set-up (scenarios/paper.toml)
    summary["paper"] = dict(stats.PAPER_TABLE1) if meta.get("scenario") == "paper" else {}
    summary["meta"] = stats.json_safe(meta)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    (out / "table.md").write_text(render_report_table(summary, meta))
    plot_eta(rows, summary, out / "eta.png", title=meta.get("title"))
    return summary


def render_report_table(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    seeds = meta.get("seeds") or []
    head = [
        f"# Sweep: {meta.get('scenario', '?')}, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per condition)"
        if seeds
        else "# Sweep",
        "",
        f"Command: `{meta.get('command', '')}`",
        "",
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
    table = stats.render_table(summary, summary.get("paper", stats.PAPER_TABLE1))
    return "\n".join(head) + "\n" + table + ("\n".join(tail) + "\n" if tail else "")


def by_seed_cond(rows: Sequence[RunRow], condition: str) -> dict[int, float]:
    return {r.seed: r.eta for r in rows if r.condition == condition and r.scored and math.isfinite(r.eta)}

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

from hysense.launch import stats
from hysense.launch.stats import CSV_COLUMNS, RunRow

PRIOR_KEYS = ("known-targets", "known-obstacles")  # the conditions' options that set what is known at the start


def prior_differs(rows: Sequence[RunRow], conditions: Sequence[str], baseline: str) -> dict[str, str]:
    """The conditions whose prior knowledge differs from the baseline's, each with what differs: the
    targets or obstacles known a priori (launch/conditions.py), or W0 on the seeds both scored (a
    survey or a prior the two do not share). Their ratio over the baseline measures what they knew as
    well as how they planned, so the table sets them apart."""
    from hysense.launch.conditions import CONDITIONS

    base = CONDITIONS.get(baseline, {})
    w0_base = {r.seed: r.W0 for r in rows if r.condition == baseline and r.scored}
    out: dict[str, str] = {}
    for c in conditions:
        if c == baseline:
            continue
        why = [f"{k.replace('-', ' ')}: {CONDITIONS[c][k]} (baseline {base[k]})" for k in PRIOR_KEYS
               if c in CONDITIONS and k in base and CONDITIONS[c].get(k) != base.get(k)]
        w0 = {r.seed: r.W0 for r in rows if r.condition == c and r.scored}
        both = sorted(set(w0) & set(w0_base))
        n = sum(w0[sd] != w0_base[sd] for sd in both)
        if n:
            why.append(f"W0 differs on {n} of {len(both)} seeds")
        if why:
            out[c] = "; ".join(why)
    return out


def plot_eta(rows: Sequence[RunRow], summary: dict[str, Any], path: Path, title: str | None = None,
             metric: str = "eta") -> None:
    """Two panels, one above the other, legible at the width of a README (about 1000 px wide, type of
    12–13 pt). Top, the metric (η, or a budget mission's score) of every run (filled dot: goal reached,
    hollow: failed), one grey line per seed across the conditions, each condition's mean with its 95 %
    bootstrap interval (black square and bar), and the paper's η (red diamond). Bottom, the ratio of
    the metric's mean over the baseline's with its paired 95 % interval (black), each seed's own
    ratio (dots), the paper's ratio (red diamond) and 1 (dashed); a condition whose prior knowledge
    differs from the baseline's (summary ``prior_differs``) is hatched and drawn grey, since its ratio
    is not comparable with the others'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(summary["conditions"])
    base = summary.get("baseline", stats.BASELINE)
    paper = (summary.get("paper", {}) or {}) if metric == "eta" else {}
    # the ratios of this metric: the summary's own, or η's beside a score summary
    comp = summary if summary.get("metric", "eta") == metric else summary.get(metric, {})
    differ = summary.get("prior_differs") or {}
    xs = {c: k for k, c in enumerate(names)}
    others = [c for c in names if c != base]
    two = bool(others) and base in names
    rotate = 20 if max(len(names), len(others)) > 4 else 0
    with plt.rc_context({"font.size": 13, "axes.titlesize": 13, "axes.labelsize": 13, "xtick.labelsize": 12,
                         "ytick.labelsize": 12, "legend.fontsize": 11}):
        fig, axes = plt.subplots(2 if two else 1, 1, figsize=(10.0, 11.5 if two else 6.0), dpi=100, squeeze=False)
        ax = axes[0, 0]
        by_seed: dict[int, dict[str, float]] = {}
        for r in rows:
            if r.scored and r.condition in xs and _finite(getattr(r, metric)):
                by_seed.setdefault(r.seed, {})[r.condition] = getattr(r, metric)
        jitter = {sd: float(j) for sd, j in
                  zip(sorted(by_seed), np.linspace(-0.12, 0.12, max(1, len(by_seed))), strict=False)}
        for sd, vals in by_seed.items():
            pts = sorted((xs[c] + jitter[sd], v) for c, v in vals.items())
            if len(pts) > 1:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.85", lw=0.9, zorder=1)
        for r in rows:
            if r.scored and r.condition in xs and _finite(getattr(r, metric)):
                ax.scatter([xs[r.condition] + jitter.get(r.seed, 0.0)], [getattr(r, metric)], s=36, zorder=3,
                           facecolors="C0" if r.success else "none", edgecolors="C0")
        for k, c in enumerate(names):
            st = summary["conditions"][c]
            m, ci = st.get(f"{metric}_mean"), st.get(f"{metric}_ci") or [None, None]
            if m is not None and ci[0] is not None:
                ax.errorbar([xs[c] + 0.28], [m], yerr=[[max(0.0, m - ci[0])], [max(0.0, ci[1] - m)]], fmt="s",
                            color="k", ms=7, capsize=5, lw=1.6, zorder=4, label="mean, 95% CI" if k == 0 else None)
            if paper.get(c) is not None:
                first = next(n for n in names if paper.get(n) is not None)
                ax.scatter([xs[c] + 0.4], [paper[c]], marker="D", color="C3", s=48, zorder=5,
                           label="paper (Table I)" if c == first else None)
        ax.set_xticks(range(len(names)), names, rotation=rotate, ha="right" if rotate else "center")
        ax.set_xlim(-0.5, len(names) - 0.5)
        ax.set_ylabel("η = (W1 − W0) / D  (targets per m)" if metric == "eta"
                      else "score at the budget (confirmed − wrong_cost · wrong)")
        if metric == "eta":
            ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
        ax.scatter([], [], s=36, facecolors="C0", edgecolors="C0",
                   label="one run: goal reached" if metric == "eta" else "one run: completed")
        ax.scatter([], [], s=36, facecolors="none", edgecolors="C0", label="one run: failed")
        ax.plot([], [], color="0.8", lw=0.9, label="one seed across conditions")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2 if rotate else -0.1), ncol=3, frameon=False)
        ax.set_title(("η" if metric == "eta" else "score") + " per run and condition")
        if two:
            ax2 = axes[1, 0]
            ax2.axhline(1.0, color="0.5", lw=1.0, ls="--", label=f"= {base}")
            base_eta = by_seed_cond(rows, base, metric)
            for k, c in enumerate(others):
                odd = c in differ
                if odd:
                    ax2.axvspan(k - 0.45, k + 0.45, facecolor="none", edgecolor="0.75", hatch="//", lw=0, zorder=0,
                                label="prior knowledge differs from the baseline's: not comparable"
                                if c == next(n for n in others if n in differ) else None)
                mine = by_seed_cond(rows, c, metric)
                per = [mine[sd] / base_eta[sd] for sd in sorted(set(mine) & set(base_eta)) if base_eta[sd] > 0]
                ax2.scatter(k + np.linspace(-0.12, 0.12, max(1, len(per)))[: len(per)], per, s=22,
                            color="0.55" if odd else "C0", alpha=0.6, zorder=3, label="one seed" if k == 0 else None)
                ratio = (comp.get("ratios") or {}).get(c)
                rci = (comp.get("ratio_ci") or {}).get(c) or [None, None]
                if ratio is not None and rci[0] is not None:
                    ax2.errorbar([k + 0.28], [ratio], yerr=[[max(0.0, ratio - rci[0])], [max(0.0, rci[1] - ratio)]],
                                 fmt="s", color="0.45" if odd else "k", ms=7, capsize=5, lw=1.6, zorder=4,  # the point
                                 label="ratio of means, 95% CI" if k == 0 else None)  # may lie outside its bar
                if paper.get(c) is not None and paper.get(base):
                    first = next(n for n in others if paper.get(n) is not None)
                    ax2.scatter([k + 0.4], [paper[c] / paper[base]], marker="D", color="C3", s=48, zorder=5,
                                label="paper" if c == first else None)
            ax2.set_xticks(range(len(others)), others, rotation=rotate, ha="right" if rotate else "center")
            ax2.set_xlim(-0.5, len(others) - 0.5)
            sym = "η" if metric == "eta" else "score"
            ax2.set_ylabel(f"{sym} / {sym}({base}), same seeds")
            ax2.set_ylim(bottom=0)
            ax2.grid(axis="y", alpha=0.3)
            ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2 if rotate else -0.1), ncol=3, frameon=False)
            ax2.set_title(f"ratio over {base}")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


CURVE_POINTS = 201  # grid points of the mean curves on [0, X]


def run_curves(rows: Sequence[RunRow]) -> dict[str, list[tuple[list, float, float | None]]]:
    """Per condition, each scored run's (curve, wrong_cost, extent) from its result.json."""
    from hysense.launch.curves import curve_extent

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

    from hysense.launch.curves import mean_curve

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
        colour = plt.get_cmap("tab20")(k % 20)  # distinct for up to 20 conditions (C0-C9 repeat after 10)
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
    summary["prior_differs"] = prior_differs(rows, list(conditions), baseline)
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
    paper = summary.get("paper", stats.PAPER_TABLE1)
    differ = summary.get("prior_differs") or {}
    same = {c: s for c, s in summary["conditions"].items() if c not in differ}

    def render(sm: dict[str, Any], paper: dict[str, float]) -> str:
        return render_score_table(sm) if score else stats.render_table(sm, paper)

    table = render({**summary, "conditions": same}, paper)
    if differ:
        other = {c: s for c, s in summary["conditions"].items() if c in differ}
        table += "\n".join([
            "", f"Conditions whose prior knowledge differs from `{summary.get('baseline')}`'s: their ratio "
            "measures what they knew at the start as well as how they planned, and is not comparable with the "
            "ratios above.", "",
            *[f"- `{c}`: {why}" for c, why in differ.items()], "", ""]) + render(
            {**summary, "conditions": other}, paper)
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

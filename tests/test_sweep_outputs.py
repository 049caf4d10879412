"""What a sweep writes about its baseline: the default baseline is the paper's row 3 (info-flat)
where it is swept, and conditions whose prior knowledge differs from the baseline's stand apart in
the table and are hatched in the plot, instead of sharing one ratio column with the others."""

from __future__ import annotations

from pathlib import Path

from hysense.launch import stats
from hysense.launch.stats import RunRow
from hysense.launch.sweep import default_baseline
from hysense.launch.sweep_outputs import prior_differs, write_outputs


def _rows() -> list[RunRow]:
    rows = []
    for seed in range(4):
        rows.append(RunRow("info-flat", seed, "ok", eta=0.10 + 0.01 * seed, W1=6, W0=1, distance=50.0))
        rows.append(RunRow("info-known", seed, "ok", eta=0.12 + 0.01 * seed, W1=6, W0=1, distance=45.0))
        rows.append(RunRow("info-unknown", seed, "ok", eta=0.07 + 0.01 * seed, W1=6, W0=0, distance=80.0))
        # same options as the baseline's, but its runs started with another W0 on two seeds
        rows.append(RunRow("greedy-nearest", seed, "ok", eta=0.13, W1=6, W0=1 + (seed < 2), distance=40.0))
    return rows


def test_the_default_baseline_is_the_faithful_ablation_where_swept() -> None:
    assert default_baseline(["info-known", "info-flat", "random-assignment"]) == "info-flat"
    assert default_baseline(["info-known", "random-assignment"]) == stats.BASELINE


def test_prior_differs_names_what_differs() -> None:
    got = prior_differs(_rows(), ["info-flat", "info-known", "info-unknown", "greedy-nearest"], "info-flat")
    assert set(got) == {"info-unknown", "greedy-nearest"}
    assert "known targets: none (baseline all)" in got["info-unknown"] and "W0 differs on 4 of 4" in got["info-unknown"]
    assert got["greedy-nearest"] == "W0 differs on 2 of 4 seeds"


def test_the_table_sets_apart_conditions_that_knew_something_else(tmp_path: Path) -> None:
    conds = ["info-known", "info-unknown", "info-flat", "greedy-nearest"]
    summary = write_outputs(tmp_path, _rows(), conds, {"baseline": "info-flat", "scenario": "paper", "seeds": [0, 3]})
    assert summary["prior_differs"].keys() == {"info-unknown", "greedy-nearest"}
    table = (tmp_path / "table.md").read_text()
    main, _, apart = table.partition("Conditions whose prior knowledge differs")
    assert "| info-known |" in main and "| info-flat |" in main
    assert "| info-unknown |" not in main and "| greedy-nearest |" not in main
    assert "| info-unknown |" in apart and "| greedy-nearest |" in apart and "`info-unknown`: known targets" in apart


def test_the_eta_plot_is_one_panel_per_row_at_readme_width(tmp_path: Path) -> None:
    from PIL import Image

    conds = ["info-known", "info-unknown", "info-flat", "greedy-nearest"]
    write_outputs(tmp_path, _rows(), conds, {"baseline": "info-flat", "scenario": "paper", "seeds": [0, 3]})
    with Image.open(tmp_path / "eta.png") as im:
        w, h = im.size
    assert 900 <= w <= 1200 and h > 0.8 * w  # two panels stacked, not side by side at 2000 × 460

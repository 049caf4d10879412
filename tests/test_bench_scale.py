"""bench/bench_scale.py --baseline: the same missions in two checkouts, alternating, in one sitting."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.bench import bench_scale

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
def test_a_tree_against_itself_gives_the_same_missions_in_both_columns() -> None:
    res = bench_scale.run(json_out=True, argv=["--baseline", str(REPO), "--robots", "1", "--pairs", "2",
                                                "--rest", "0", "--sim-time", "3", "--topologies", "client"])
    summ = res["baseline"]["summary"]
    assert set(summ) == {"this", "baseline"}
    for name in summ:
        one = summ[name]["1"]
        assert len(one["rtf"]) == 2 and all(x > 0 for x in one["rtf"]) and all(c > 0 for c in one["cpu_s"])
        assert one["rtf_median"] == pytest.approx(sum(one["rtf"]) / 2)
    # the same code and seed: one trajectory for every run of both columns
    assert summ["this"]["1"]["hashes"] == summ["baseline"]["1"]["hashes"] and len(summ["this"]["1"]["hashes"]) == 1
    assert all(r["ticks"] == 30 for rs in res["baseline"]["runs"].values() for r in rs["1"])


def test_a_baseline_that_is_not_a_checkout_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="not a hysense checkout"):
        bench_scale.run(json_out=True, argv=["--baseline", str(tmp_path)])

"""End to end: ``hysense run`` of survey.toml, the paper's stopping rule and prior knowledge per target,
with real world, agents and coordinator processes."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.launch.score import starting_beliefs, w_count
from hysense.runtime.prior import map_class
from hysense.runtime.scenario import load_scenario
from tests import launchkit as lk

pytestmark = pytest.mark.e2e
SURVEY = str(Path(lk.PAPER).with_name("survey.toml"))


def test_a_survey_run_stops_at_the_goal_measured_and_scores_w_from_the_starting_beliefs(tmp_path: Path) -> None:
    r = lk.run([SURVEY, "--robots", "2", "--seed", "5", "--set", "coordinator.goal=3", "--no-record"], tmp_path, "sv")
    assert r.code == 0, r
    res = r.result
    assert res["completed"] is True and res["stop"] == "measured" and res["collisions"] == 0
    assert res["measured"] >= 3 and res["reason"] == f"goal reached: {res['measured']} targets measured"
    targets = {t["id"]: t for t in res["targets"]}
    assert sum(1 for t in targets.values() if t["accurate_readings"] > 0) == res["measured"]
    # the run's resolved scenario holds the survey and conditions drawn from the seed, the same as here
    sc = load_scenario(r.out / "scenario.json")
    again = load_scenario(SURVEY, seed=5)
    assert [(t.survey, t.condition) for t in sc.targets] == [(t.survey, t.condition) for t in again.targets]
    start = starting_beliefs(sc)
    truth = {int(k): v for k, v in res["true_classes"].items()}
    for j, t in targets.items():
        assert t["prior"] == pytest.approx(start[j], abs=1e-6)
        assert t["survey_readings"] == len(sc.targets[[x.id for x in sc.targets].index(j)].survey)
        assert t["condition_known"] is True and t["true_class"] == truth[j]
    # W0 and W1 (unique, true MAP class; no τ under "measured"), and η (30)
    assert res["W0"] == w_count(start, truth, None)
    final = {j: t["posterior"] for j, t in targets.items()}
    assert res["W1"] == sum(1 for j, b in final.items() if map_class(b) == truth[j])
    assert res["eta"] == pytest.approx((res["W1"] - res["W0"]) / res["distance"], rel=1e-3)
    assert res["invariants"]["no_lost_measurements"] and res["invariants"]["beliefs_rebuilt_exactly"]
    assert res["held_ticks"] == 0  # no barrier timed out: the seed's own lockstep run

"""End to end: ``hysense run`` of budget.toml with a short distance budget, real world, agents,
coordinator and recorder processes: the run completes at the budget, result.json holds the score and
its curve, and the recording's Progress view has the curve."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.launch.score import correct_and_wrong
from tests import launchkit as lk

pytestmark = pytest.mark.e2e
BUDGET = str(Path(lk.PAPER).with_name("budget.toml"))


def test_a_budget_run_completes_at_the_budget_with_its_score_curve(tmp_path: Path) -> None:
    r = lk.run([BUDGET, "--seed", "100", "--set", "mission.budget=12", "--set", "world.step_timeout=30"],
               tmp_path, "bud", timeout=400)
    assert r.code == 0, r
    res = r.result
    assert res["completed"] is True and res["stop"] == "budget" and res["collisions"] == 0
    assert res["reason"].startswith("budget spent (12 m of team distance)"), res["reason"]
    assert res["distance"] >= 12.0  # the world's odometry; the coordinator stopped on the agents' reports
    cols, curve = res["curve_columns"], res["curve"]
    assert cols == ["tick", "distance", "confirmed", "wrong", "entropy"] and len(curve) >= 2
    ticks = [row[0] for row in curve]
    dist = [row[1] for row in curve]
    assert ticks == sorted(ticks) and dist == sorted(dist) and dist[0] == 0.0
    assert 12.0 <= dist[-1] <= res["distance"] + 1e-6 and ticks[-1] <= res["ticks"]
    # the curve ends where result.json's own count of the final beliefs is
    truth = {int(k): v for k, v in res["true_classes"].items()}
    beliefs = {int(k): v for k, v in res["beliefs"].items()}
    confirmed, wrong, _ = correct_and_wrong(beliefs, truth, 0.95)
    assert (curve[-1][2], curve[-1][3]) == (res["confirmed"], res["wrong"]) == (confirmed, wrong)
    assert res["score"] == confirmed - res["wrong_cost"] * wrong
    assert curve[-1][4] == pytest.approx(res["entropy"], abs=1e-3)
    assert res["held_ticks"] == 0 and res["invariants"]["no_lost_measurements"]
    # the recording: the launcher's score curve is drawn in the Progress view
    from hysense.recorder.inspect import inspect_rrd

    info = inspect_rrd(r.out / "run.rrd")
    for path in ("/metrics/score", "/metrics/confirmed", "/metrics/wrong", "/metrics/team_distance"):
        assert info["entities"].get(path) == len(curve) + 1, path  # one row per point and the series' name

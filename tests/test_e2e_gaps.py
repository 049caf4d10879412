"""Lost reports are repaired from their agents (runtime/gaps.py): same trajectory, nothing lost, and no
barrier of the coordinator ever sits out its step timeout."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests import launchkit as lk

pytestmark = pytest.mark.e2e

SHORT = ["--robots", "2", "--seed", "331", "--no-record", "--set", "coordinator.goal=2",
         "--set", "world.time_limit=20"]


def test_lost_reports_change_nothing_and_cost_no_step_timeout(tmp_path: Path) -> None:
    free = lk.run([lk.PAPER, *SHORT], tmp_path / "free", "gapfree")
    spec = "drop:robot/*/report:0.1"
    lossy = lk.run([lk.PAPER, *SHORT, "--fault", spec, "--log-level", "info"], tmp_path / "lossy", "gaps")
    for r in (free, lossy):
        assert r.code == 0, r
        assert r.result["ticks"] >= 70, r.result["ticks"]
    res = lossy.result
    assert res["lost_measurements"] == 0
    assert res["measurements"] == free.result["measurements"] and sum(res["measurements"].values()) > 0
    assert res["trajectory_hash"] == free.result["trajectory_hash"]
    # the fault did act: about 16 of the 160-odd reports were dropped, and each was asked for
    logs = lossy.out / "logs"
    coord = (logs / "coordinator.log").read_text()
    assert "no report from robot" not in coord, coord[-2000:]  # (the step-timeout warning)
    assert "pulling its log" not in coord  # no report was given up on and repaired from the log
    asked = re.search(r"(\d+) report\(s\) asked for \((\d+) answered", coord)
    assert asked is not None, coord[-2000:]
    assert int(asked[2]) >= 5, asked[0]

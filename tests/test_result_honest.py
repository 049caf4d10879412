"""A run never overstates: the summary line, the exit status and result.json's atomic write."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hysense.launch.result import (
    EXIT_FAILED,
    EXIT_INVARIANTS,
    EXIT_OK,
    exit_status,
    failed_invariants,
    summary_line,
    write_result,
)

CLEAN = {"completed": True, "reason": "goal reached: 6 targets classified", "W1": 6, "wrong": 0, "distance": 43.2,
         "eta": 0.139, "collisions": 0, "sim_time": 17.9, "wall_time": 16.0, "held_ticks": 0, "watchdog_stops": 0,
         "lost_measurements": 0, "unreported_measurements": 0, "faults": [],
         "invariants": {"mission_completed": True, "deterministic": True, "no_lost_measurements": True,
                        "no_collisions": True}}


def test_a_clean_run_says_only_what_it_scored_and_exits_0() -> None:
    line = summary_line(CLEAN)
    assert line.startswith("completed: goal reached") and "held" not in line and "unreported" not in line
    assert exit_status(CLEAN) == EXIT_OK and failed_invariants(CLEAN) == []


@pytest.mark.parametrize("key,words", [("held_ticks", "held ticks"), ("watchdog_stops", "watchdog stops of live"),
                                       ("lost_measurements", "lost measurements"),
                                       ("unreported_measurements", "unreported measurements")])
def test_every_count_that_is_not_zero_is_on_the_summary_line(key: str, words: str) -> None:
    r = {**CLEAN, key: 7}
    assert f"7 {words}" in summary_line(r)


def test_a_completed_run_that_broke_an_invariant_exits_3_and_says_which() -> None:
    r = {**CLEAN, "unreported_measurements": 12,
         "invariants": {**CLEAN["invariants"], "no_lost_measurements": False}}
    assert exit_status(r) == EXIT_INVARIANTS
    assert "invariants FAILED: no_lost_measurements" in summary_line(r)
    held = {**CLEAN, "held_ticks": 3, "invariants": {**CLEAN["invariants"], "deterministic": False}}
    assert exit_status(held) == EXIT_INVARIANTS and "deterministic" in summary_line(held)
    realtime = {**CLEAN, "invariants": {**CLEAN["invariants"], "deterministic": None}}  # does not apply
    assert exit_status(realtime) == EXIT_OK
    failed = {**CLEAN, "completed": False, "invariants": {**CLEAN["invariants"], "mission_completed": False}}
    assert exit_status(failed) == EXIT_FAILED and summary_line(failed).startswith("FAILED")


def test_result_json_is_replaced_whole_or_not_at_all(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    write_result(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1}
    write_result(path, {"a": 2, "b": [1, 2]})
    assert json.loads(path.read_text()) == {"a": 2, "b": [1, 2]}

    class Unwritable:
        def __str__(self) -> str:
            raise RuntimeError("cannot be written")

    with pytest.raises(RuntimeError):
        write_result(path, {"a": 3, "bad": Unwritable()})
    assert json.loads(path.read_text()) == {"a": 2, "b": [1, 2]}  # the old file, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]  # no temporary file left

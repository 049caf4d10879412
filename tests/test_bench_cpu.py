"""bench/bench_cpu.py: CPU per tick from two runs that differ only in length."""

from __future__ import annotations

import pytest

from hysense.bench.bench_cpu import per_tick


def _res(ticks: int, cpus: list[tuple[str, str, float]]) -> dict:
    return {"ticks": ticks, "processes": [{"role": r, "id": i, "cpu_s": c} for r, i, c in cpus]}


def test_start_up_cancels_out_and_roles_keep_their_processes():
    short = _res(200, [("world", "0", 0.9), ("agent", "0", 1.0), ("agent", "1", 1.2)])
    long = _res(1200, [("world", "0", 2.9), ("agent", "0", 2.5), ("agent", "1", 2.2)])
    assert per_tick(short, long) == {"world": [2.0], "agent": [1.5, 1.0]}


def test_runs_that_cannot_be_differenced_are_refused():
    a = _res(200, [("world", "0", 1.0)])
    with pytest.raises(ValueError, match="no more ticks"):
        per_tick(a, _res(200, [("world", "0", 2.0)]))
    with pytest.raises(ValueError, match="different processes"):
        per_tick(a, _res(900, [("coordinator", "0", 2.0)]))
    with pytest.raises(ValueError, match="only 70 ticks"):  # what 16 robots gave: the long run ended at the goal
        per_tick(a, _res(270, [("world", "0", 2.0)]))

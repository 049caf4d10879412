"""Faults in the bus layer (runtime/faults.py): the specs, drop and duplicate statistics with seeded
repeatability, delays that are never early and keep order, and a faulty bus on the publishing side."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.faults import FaultInjector, FaultSpecError, parse_fault, parse_faults
from hysense.runtime.messages import Command, Control
from tests.buskit import Inbox, open_bus, subscribed
from tests.helpers import router, run_id


@pytest.fixture
def ep() -> Iterator[str]:
    with router() as endpoint:
        yield endpoint


def test_fault_specs_parse_and_launcher_kinds_are_ignored() -> None:
    assert parse_fault("drop:robot/*/report:0.25") is not None
    rules = parse_faults(["kill:agent:1@30", "drop:robot/*/report:0.25", "delay:coord/**:150",
                          "duplicate:robot/0/cmd:1"])
    assert [(r.kind, r.pattern, r.value) for r in rules] == [
        ("drop", "robot/*/report", 0.25), ("delay", "coord/**", 150.0), ("duplicate", "robot/0/cmd", 1.0)]
    for bad in ("drop:robot/*/report:1.5", "drop:robot/*/report", "delay:x:-3", "drop::0.1",
                "duplicate:robot/0/cmd:often"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)


def _sent_through(inj: FaultInjector, key: str, n: int) -> list[bytes]:
    out: list[bytes] = []
    kf = inj.for_key(key)
    assert kf is not None
    for i in range(n):
        kf.apply(i.to_bytes(4, "little"), out.append)
    return out


def _binomial_ok(count: int, n: int, p: float) -> bool:
    sd = (n * p * (1 - p)) ** 0.5
    return abs(count - n * p) <= 5 * sd


def test_drop_statistics_and_seeded_repeatability() -> None:
    run = "r1"
    n = 4000
    inj = FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=11)
    out = _sent_through(inj, keys.report(run, 2), n)
    assert _binomial_ok(n - len(out), n, 0.3)
    assert inj.for_key(keys.cmd(run, 2)) is None  # not matched: untouched
    assert inj.for_key(keys.report(run, 2)).stats.dropped == n - len(out)  # type: ignore[union-attr]
    again = _sent_through(FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=11),
                          keys.report(run, 2), n)
    assert again == out  # same seed, same messages lost
    other = _sent_through(FaultInjector.from_specs(["drop:robot/*/report:0.3"], run, seed=12),
                          keys.report(run, 2), n)
    assert other != out


def test_duplicate_statistics() -> None:
    n = 4000
    inj = FaultInjector.from_specs(["duplicate:robot/0/cmd:0.2"], "r1", seed=3)
    out = _sent_through(inj, keys.cmd("r1", 0), n)
    assert _binomial_ok(len(out) - n, n, 0.2)
    assert sorted(set(out)) == sorted(i.to_bytes(4, "little") for i in range(n))  # every one at least once
    always = _sent_through(FaultInjector.from_specs(["duplicate:robot/0/cmd:1"], "r1"), keys.cmd("r1", 0), 10)
    assert len(always) == 20


def test_delay_never_early_and_keeps_order() -> None:
    inj = FaultInjector.from_specs(["delay:coord/plan:80"], "r1", seed=0)
    arrived: list[tuple[bytes, float]] = []
    done = threading.Event()

    def send(b: bytes) -> None:
        arrived.append((b, time.monotonic()))
        if len(arrived) == 5:
            done.set()

    kf = inj.for_key(keys.plan("r1"))
    assert kf is not None
    sent_at = []
    try:
        for i in range(5):
            sent_at.append(time.monotonic())
            kf.apply(bytes([i]), send)
        assert inj.pending() >= 1  # queued on the timer thread, the caller went on
        assert done.wait(10.0)
        assert [b for b, _ in arrived] == [bytes([i]) for i in range(5)]
        assert all(t - s >= 0.080 for (_, t), s in zip(arrived, sent_at, strict=True))
    finally:
        inj.close()


def test_bus_faults_on_the_publishing_side(ep: str) -> None:
    run = run_id()
    faulty = Bus(BusConfig(run, connect=[ep], faults=["drop:robot/*/report:0.5", "delay:robot/0/cmd:300",
                                                      "kill:agent:0@5"], fault_seed=7), "agent", "0", 1)
    rx = open_bus(run, ep, "coordinator")
    try:
        from hysense.runtime.messages import Report

        reports, cmds, events = Inbox(), Inbox(), Inbox()
        rx.subscribe(keys.report(run, 0), Report, reports)
        rx.subscribe(keys.cmd(run, 0), Command, cmds)
        rx.subscribe(keys.control(run), Control, events)  # an unaffected key
        assert all(subscribed(faulty, k) for k in (keys.report(run, 0), keys.cmd(run, 0), keys.control(run)))
        n = 400
        for k in range(n):
            faulty.put(keys.report(run, 0), Report(k=k, robot=0, incarnation=1, pose=(0.0, 0.0, 0.0),
                                                  vel=(0.0, 0.0), mode="explore", distance=0.0,
                                                  new_obstacles=[], new_targets=[], measurements=[]))
        faulty.put(keys.cmd(run, 0), Command(0, 0, 1, 0.0, 0.0))
        assert faulty.faults.pending() == 1  # the delayed command waits on the timer thread
        faulty.put(keys.control(run), Control(cmd="shutdown"))
        assert events.wait(1) and cmds.wait(1, timeout=10.0)
        stats = faulty.faults.stats()[keys.report(run, 0)]
        assert reports.wait(n - stats.dropped, timeout=10.0)
        time.sleep(0.1)
        assert len(reports.items) == n - stats.dropped
        assert _binomial_ok(stats.dropped, n, 0.5)
    finally:
        faulty.close()
        rx.close()

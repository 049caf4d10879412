"""Fault injection by the launcher.

Specs, on the command line (``--fault SPEC``, repeatable) or in the scenario (``[[faults]]``):

- ``kill:ROLE[:ID]@T``     SIGKILL the process at sim time T (ROLE: world, coordinator, agent, router)
- ``stop:ROLE[:ID]@T+D``   SIGSTOP at sim time T, SIGCONT D wall seconds later (a hung process)
- ``drop:KEY:P``           the bus drops each matching put with probability P   (applied in the nodes)
- ``delay:KEY:MS``         the bus delays each matching put by MS milliseconds   (applied in the nodes)
- ``duplicate:KEY:P``      the bus sends each matching put twice with probability P (in the nodes)
- ``garbage:KEY:RATE``     a rogue process publishes random bytes and wrong-schema msgpack on KEY at RATE/s

KEY is a key expression relative to ``hs/{run}/`` (``robot/*/report``); one that touches no key that
messages are put on (docs/PROTOCOL.md §3: written with the ``hs/{run}/`` prefix, naming a robot or a key
that does not exist, or only queryables) is refused before anything starts (runtime/keys.py,
``check_fault_pattern``), so that a fault cannot silently miss; so is a number that is not one, not
finite or out of its range (a delay over a minute, a garbage rate over 10 000/s, a time like 1.2.3).
Every spec is parsed by ``runtime.faults.parse_spec``, the launcher's and the nodes' one parser.
What follows a kill is the role's restart policy (``--restart ROLE=never|on-failure``). Each
fault's time injected, detected (the process's liveliness token vanished, or a reject counted) and
recovered (its work moved on or it came back) go to ``result.json`` under ``faults`` and to the Rerun ``events`` log.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from typing import Any

from hysense.runtime.faults import BUS_KINDS, ROLES, SIGNAL_KINDS, parse_spec
from hysense.runtime.scenario import Scenario

__all__ = ["BUS_KINDS", "ROLES", "SIGNAL_KINDS", "Fault", "FaultPlan", "parse_fault"]


@dataclasses.dataclass
class Fault:
    spec: str
    kind: str
    role: str | None = None
    node_id: str | None = None
    at: float | None = None  # sim time
    duration: float | None = None  # wall seconds (stop)
    key: str | None = None
    value: float | None = None
    injected_sim: float | None = None
    injected_wall: float | None = None
    detected_sim: float | None = None
    detected_wall: float | None = None
    recovered_sim: float | None = None
    recovered_wall: float | None = None
    cont_at: float | None = None  # wall time of SIGCONT
    victim_incarnation: int | None = None
    note: str = ""
    missed: str | None = None  # why a timed fault was not injected (then ``injected`` is None)

    def record(self, t0: float) -> dict[str, Any]:
        def rel(x: float | None) -> float | None:
            return None if x is None else round(x - t0, 4)

        injected = None if self.missed is not None else self.injected_sim
        out = {"spec": self.spec, "kind": self.kind, "injected": injected, "detected": self.detected_sim,
               "recovered": self.recovered_sim, "injected_wall": rel(self.injected_wall),
               "detected_wall": rel(self.detected_wall), "recovered_wall": rel(self.recovered_wall)}
        if self.detected_wall is not None and self.injected_wall is not None:
            out["detect_latency_s"] = round(self.detected_wall - self.injected_wall, 4)
        if self.recovered_wall is not None and self.injected_wall is not None:
            out["recover_latency_s"] = round(self.recovered_wall - self.injected_wall, 4)
        if self.note:
            out["note"] = self.note
        if self.missed is not None:
            out["not_injected"] = True
            out["missed"] = self.missed
        return out


def parse_fault(spec: str, scenario: Scenario) -> Fault:
    """Parse and check one spec; ValueError with a one-line reason. The one parser of every kind is
    ``runtime.faults.parse_spec``, which the nodes use too."""
    f = parse_spec(spec, scenario.robots.count)
    return Fault(spec, f.kind, f.role, f.node_id, f.at, f.duration, f.key, f.value)


class FaultPlan:
    """The faults of one run: injects signal faults at their sim time, watches for their detection
    and recovery through the launcher's liveliness view and the coordinator's plans."""

    def __init__(self, faults: list[Fault], scenario: Scenario):
        self.faults = faults
        self.scenario = scenario
        self._t0 = time.monotonic()
        self._started_rogues = False
        self._watching = False
        self._last_plan: Any = None
        self._plans_after: dict[int, Any] = {}

    @classmethod
    def from_specs(cls, specs: list[str], scenario: Scenario) -> FaultPlan:
        return cls([parse_fault(s, scenario) for s in specs], scenario)

    # --------------------------------------------------------------- called by the launcher loop
    def _watch(self, m: Any) -> None:
        from hysense.runtime.messages import Plan

        self._t0 = m.t_wall0
        m.bus.watch_alive(lambda peer, alive: self._on_alive(m, peer, alive))
        m.bus.subscribe(f"hs/{m.o.run_id}/coord/plan", Plan, lambda k, p: self._on_plan(m, p))
        self._watching = True

    def _on_alive(self, m: Any, peer: Any, alive: bool) -> None:
        now = time.monotonic()
        for f in self.faults:
            if f.kind not in SIGNAL_KINDS or f.injected_wall is None:
                continue
            role = "agent" if f.role == "agent" else f.role
            if f.role == "router":
                # the router carries no token: its loss shows as every token vanishing at once
                if not alive and f.detected_wall is None:
                    f.detected_wall, f.detected_sim = now, m.sim_t
                elif alive and f.detected_wall is not None and f.recovered_wall is None and peer.role == "world":
                    f.recovered_wall, f.recovered_sim = now, m.sim_t
                continue
            if peer.role != role or peer.id != f.node_id:
                continue
            if not alive and f.detected_wall is None and (f.victim_incarnation is None
                                                         or peer.incarnation == f.victim_incarnation):
                f.detected_wall, f.detected_sim = now, m.sim_t
                m.log_event(f"fault detected: {f.spec} ({peer.role} {peer.id} token gone)")
            elif alive and f.detected_wall is not None and f.recovered_wall is None and f.role != "agent":
                f.recovered_wall, f.recovered_sim = now, m.sim_t
                m.log_event(f"fault recovered: {f.spec} ({peer.role} {peer.id} back, incarnation "
                            f"{peer.incarnation})")
            elif alive and f.kind == "stop" and f.role == "agent" and f.detected_wall is not None \
                    and f.recovered_wall is None:
                f.recovered_wall, f.recovered_sim = now, m.sim_t
                m.log_event(f"fault recovered: {f.spec} (agent {peer.id} back)")

    def _on_plan(self, m: Any, plan: Any) -> None:
        now = time.monotonic()
        for f in self.faults:
            if f.kind != "kill" or f.role != "agent" or f.detected_wall is None or f.recovered_wall is not None:
                continue
            rid = int(f.node_id or 0)
            if not plan.assignments.get(rid):
                f.recovered_wall, f.recovered_sim = now, m.sim_t
                m.log_event(f"fault recovered: {f.spec} (robot {rid} holds no targets; its work moved on)")

    def step(self, m: Any) -> None:
        if m.bus is None:
            return
        if not self._watching:
            self._watch(m)
        if not self._started_rogues:
            self._started_rogues = True
            for f in self.faults:
                if f.kind == "garbage":
                    self._start_rogue(m, f)
                elif f.kind in BUS_KINDS:
                    f.injected_wall, f.injected_sim = time.monotonic(), 0.0
                    f.note = "applied by every node's bus on matching puts for the whole run"
        now = time.monotonic()
        for f in self.faults:
            if f.kind in SIGNAL_KINDS and f.injected_wall is None and m.sim_t >= (f.at or 0.0):
                self._inject(m, f)
            if f.kind == "stop" and f.cont_at is not None and now >= f.cont_at:
                self._cont(m, f)

    def release(self, m: Any) -> None:
        """At the end of the mission: SIGCONT every process a ``stop`` fault still holds (the mission
        may end before its D seconds are up), so that it can exit cleanly on the shutdown."""
        for f in self.faults:
            if f.kind == "stop" and f.cont_at is not None:
                self._cont(m, f, f" (the mission ended before {f.spec} was over)")

    def _cont(self, m: Any, f: Fault, why: str = "") -> None:
        """SIGCONT the process a stop fault holds, once."""
        f.cont_at = None
        for c in m.sup.children:
            if c.role == f.role and c.node_id == f.node_id:
                m.sup.signal(c, signal.SIGCONT)
        m.log_event(f"SIGCONT {f.role} {f.node_id}{why}")

    def _inject(self, m: Any, f: Fault) -> None:
        target = [c for c in m.sup.children if c.role == f.role and c.node_id == f.node_id]
        if not target:
            f.missed = f"no {f.role} {f.node_id} process runs on this host"
            f.injected_wall = time.monotonic()
            return
        c = target[0]
        f.victim_incarnation = c.incarnation
        sig = signal.SIGKILL if f.kind == "kill" else signal.SIGSTOP
        ok = m.sup.signal(c, sig)
        f.injected_wall, f.injected_sim = time.monotonic(), m.sim_t
        if not ok:
            f.missed = "the process was not running"
        if f.kind == "stop":
            f.cont_at = f.injected_wall + (f.duration or 0.0)
        m.log_event(f"fault injected: {f.spec} ({signal.Signals(sig).name} to {c.name} pid {c.pid})")

    def _start_rogue(self, m: Any, f: Fault) -> None:
        from hysense.launch.supervisor import RestartPolicy

        args = ["-m", "hysense.launch.rogue", "--run", m.o.run_id, "--connect", m.router_ep, "--key", f.key or "",
                "--rate", str(f.value or 0.0), "--robots", str(self.scenario.robots.count),
                "--seed", str(self.scenario.seed)]
        if m.secure_dir is not None:
            args += ["--zenoh-config", str(m.secure_dir / "rogue-0.json5")]
        c = m.sup.add("rogue", str(len([x for x in m.sup.children if x.role == "rogue"])),
                      lambda inc: [sys.executable, *args], RestartPolicy("never"))
        m.sup.start(c)
        f.injected_wall, f.injected_sim = time.monotonic(), m.sim_t
        m.log_event(f"fault injected: {f.spec} (rogue publisher pid {c.pid})")

    # --------------------------------------------------------------- at the end
    def report(self, m: Any, result: dict[str, Any]) -> dict[str, Any]:
        """``faults``: one record per fault. A timed fault whose time the mission never reached (or
        whose process was not there) has ``injected: null``, ``not_injected: true`` and ``missed``."""
        end = result.get("sim_time", m.sim_t)
        for f in self.faults:
            if f.kind in SIGNAL_KINDS and f.injected_wall is None and f.missed is None:
                f.missed = f"the mission ended at sim time {end:.1f} s, before {f.at:g} s"
                m.log_event(f"fault NOT injected: {f.spec} ({f.missed})")
        out = [f.record(m.t_wall0) for f in self.faults]
        for f, rec in zip(self.faults, out, strict=True):
            if f.kind in ("garbage",) and f.detected_sim is None:
                total = sum(result.get("rejected", {}).values()) if isinstance(result.get("rejected"), dict) else 0
                if total:
                    rec["detected"] = "rejected by the subscribers (see rejected)"
        return {"faults": out}

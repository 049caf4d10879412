"""The CPU scheduling policy of a hysense process: SCHED_BATCH in lockstep (Linux).

A lockstep tick is a chain of hand-offs between processes: the world puts each robot's observation,
then the Tick; an agent puts its command, then its report; the router relays each of them. With
Linux's default policy (SCHED_OTHER) a process that wakes another is often preempted by it on the
spot, so the world is taken off the CPU between two observations, an agent between its command and
its report, and each process comes back to cold caches. SCHED_BATCH tells the scheduler that the
process does not need its wake-ups served at once: it does not preempt on waking, and each process
runs until it blocks, so a tick's hand-offs cost a wake-up each instead of a preemption each
(BENCHMARKS.md, "Scale", has the measurements).

Realtime runs keep the policy they were started with: there a tick is due at a wall-clock time, and
a wake-up served late is a late tick. ``--sched batch`` or ``--sched inherit`` overrides the choice.

A policy belongs to a thread, and a thread passes it on to the threads it starts (and a process to
its children): :func:`apply` sets it for every thread the process has (numpy's, say), and runs first
thing in a process, before Zenoh starts its threads. Lowering one's own policy to SCHED_BATCH needs
no privilege.
"""

from __future__ import annotations

import contextlib
import os

CHOICES = ("auto", "batch", "inherit")


def resolve(choice: str, lockstep: bool) -> str:
    """``batch`` or ``inherit``: what ``choice`` means for a lockstep (or realtime) run."""
    if choice not in CHOICES:
        raise ValueError(f"--sched: expected one of {', '.join(CHOICES)}, got {choice!r}")
    if choice == "auto":
        return "batch" if lockstep else "inherit"
    return choice


def apply(choice: str, lockstep: bool = True) -> str:
    """Set this thread's policy (and so that of every thread and process it starts from now on) as
    ``choice`` says; return a few words on what is in force. ``auto`` leaves a process alone that
    was started under another policy than SCHED_OTHER (someone chose it: chrt, a service file)."""
    want = resolve(choice, lockstep)
    if want == "inherit":
        return "inherited"
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_BATCH"):
        return "inherited (no SCHED_BATCH on this system)"
    current = os.sched_getscheduler(0)
    if current == os.SCHED_BATCH:
        return "batch"
    if choice == "auto" and current != os.SCHED_OTHER:
        return "inherited (started under another policy than SCHED_OTHER)"
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError as exc:
        return f"inherited (SCHED_BATCH refused: {exc})"
    try:
        others = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        others = []
    for tid in others:  # (on Linux a thread id names one thread here)
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
    return "batch"

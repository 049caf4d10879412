"""The CPU scheduling policy (runtime/sched.py): SCHED_BATCH in lockstep, for every thread of a node,
Zenoh's included; left alone in realtime and when someone chose another policy."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hysense.runtime import sched
from tests.helpers import REPO, Children, child_env, free_endpoint, router, run_id, wait_until

pytestmark = pytest.mark.skipif(not hasattr(os, "SCHED_BATCH") or not Path("/proc/self/task").is_dir(),
                                reason="SCHED_BATCH and /proc are Linux's")
PAPER = str(REPO / "scenarios" / "paper.toml")


def policies(pid: int) -> dict[int, int]:
    """Each thread's policy (field 41 of /proc/PID/task/TID/stat)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue  # a thread that ended meanwhile
        out[int(tid)] = int(stat.rsplit(")", 1)[1].split()[38])
    return out


def test_resolve() -> None:
    assert sched.resolve("auto", lockstep=True) == "batch"
    assert sched.resolve("auto", lockstep=False) == "inherit"
    assert sched.resolve("batch", lockstep=False) == "batch"
    assert sched.resolve("inherit", lockstep=True) == "inherit"
    with pytest.raises(ValueError, match="--sched"):
        sched.resolve("fifo", lockstep=True)


def _in_child(code: str) -> list[str]:
    """Run ``code`` in a fresh interpreter (the policy would stick to this one); its stdout lines."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO,
                         env=child_env())
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


START_A_THREAD = """
import os, threading
from hysense.runtime import sched
os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # as a shell starts it, whatever ran this test
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True); t.start()  # a thread older than apply()
"""


def test_apply_sets_every_thread_and_what_they_start() -> None:
    got = _in_child(START_A_THREAD + """
print(sched.apply("auto", lockstep=True))
t2 = threading.Thread(target=ev.wait, daemon=True); t2.start()
print(*sorted({os.sched_getscheduler(int(x)) for x in os.listdir("/proc/self/task")}))
print(os.SCHED_BATCH)
""")
    assert got[0] == "batch" and got[1:-1] == [got[-1]]  # every thread, old and new, SCHED_BATCH


def test_realtime_and_a_chosen_policy_are_left_alone() -> None:
    got = _in_child(START_A_THREAD + """
print(sched.apply("auto", lockstep=False), os.sched_getscheduler(0) == os.SCHED_OTHER)
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # someone chose SCHED_IDLE
print(sched.apply("auto", lockstep=True).split()[0], os.sched_getscheduler(0) == os.SCHED_IDLE)
print(sched.apply("batch", lockstep=True), os.sched_getscheduler(0) == os.SCHED_BATCH)  # unless told
""")
    assert got == ["inherited", "True", "inherited", "True", "batch", "True"]


def test_router_and_node_threads_run_under_sched_batch() -> None:
    """Zenoh's threads start after apply(): in a router and a world node every thread is SCHED_BATCH."""
    ep = free_endpoint()
    with Children() as kids:
        r = kids.spawn(["-m", "hysense.runtime.router", "--listen", ep, "--sched", "batch"])
        assert r.stdout is not None and r.stdout.readline().startswith(b"ready"), kids.stderr(r)
        assert all(p == os.SCHED_BATCH for p in policies(r.pid).values()), policies(r.pid)
        assert len(policies(r.pid)) > 1  # Zenoh's threads are among them
        w = kids.spawn(["-m", "hysense.world", "--run", run_id("sched"), "--scenario", PAPER, "--connect", ep,
                        "--no-record", "--log-level", "INFO"])
        assert wait_until(lambda: "scheduling batch" in kids.stderr(w), 30.0), kids.stderr(w)
        pol = policies(w.pid)
        assert len(pol) > 1 and all(p == os.SCHED_BATCH for p in pol.values()), pol
    mine = os.sched_getscheduler(0)
    with router() as ep2, Children() as kids:  # realtime: as started (as this process runs)
        w = kids.spawn(["-m", "hysense.world", "--run", run_id("sched"), "--scenario", PAPER, "--connect", ep2,
                        "--no-record", "--log-level", "INFO", "--realtime", "4"], env=child_env())
        assert wait_until(lambda: "scheduling inherited" in kids.stderr(w), 30.0), kids.stderr(w)
        assert all(p == mine for p in policies(w.pid).values())

"""An insider holding robot 0's credentials tries to write through reads (launch/rogue.py --insider):
forged Observations, Plans and Commands as the payloads of requests to every queryable of the run, the
repair requests ``KEY?k=K`` for ticks not produced yet included, and (``--secure``) puts on the keys of
the other processes. A query is a read: the mission's trajectory hash is the fault-free run's, and the
attempts are counted (by the nodes, in result.json's ``rejected``; under ``--secure`` the router drops
them before any node sees one).
"""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest

from tests import launchkit as lk
from tests.helpers import Children, free_endpoint, wait_until
from tests.test_secure import _port_open

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]

ARGS = [lk.PAPER, "--robots", "3", "--seed", "5", "--no-record", "--set", "world.time_limit=120",
        "--set", "coordinator.goal=12", "--set", "world.step_timeout=30"]  # (a held tick is no longer the seed's run)


def _with_insider(tmp: Path, tag: str, secure: bool) -> tuple[lk.Run, dict[str, int]]:
    ep = free_endpoint()
    if secure:
        ep = "tls/" + ep.split("/", 1)[1]
    proc, out, run = lk.start([*ARGS, "--listen", ep, *(["--secure"] if secure else [])], tmp, tag)
    cfg = out / "secure" / "agent-0.json5"
    with Children() as kids:
        try:
            assert wait_until(lambda: proc.poll() is not None or (_port_open(ep) and (cfg.exists() or not secure)),
                              timeout=60.0, interval=0.05), "the run's router never listened"
            argv = ["-m", "hysense.launch.rogue", "--insider", "--run", run, "--connect", ep, "--robots", "3",
                    "--rate", "4"]
            if secure:
                argv += ["--zenoh-config", str(cfg), "--puts"]
            ins = kids.spawn(argv)
            r = lk.finish(proc, out, run, timeout=400.0)
            ins.send_signal(signal.SIGTERM)
            try:
                text, _ = ins.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"the insider did not stop: {kids.stderr(ins)}") from None
        finally:
            if proc.poll() is None:
                lk.kill_tree(proc, run)
    assert ins.returncode == 0, kids.stderr(ins)
    lk.assert_no_orphans(r)
    return r, json.loads(text.decode().strip().splitlines()[-1])


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> lk.Run:
    r = lk.run(ARGS, tmp_path_factory.mktemp("clean"), "clean")
    assert r.code == 0 and r.result["trajectory_hash"], r
    return r


def _same_mission(r: lk.Run, clean: lk.Run) -> None:
    assert r.code == 0, r
    assert (r.result.get("held_ticks") or 0) == 0, "a held tick: no longer the seed's run (the machine was too slow)"
    for key in ("trajectory_hash", "ticks", "measurements", "beliefs", "W1", "distance"):
        assert r.result[key] == clean.result[key], key


def test_an_open_run_reads_no_query_payload(tmp_path: Path, clean: lk.Run) -> None:
    r, counts = _with_insider(tmp_path, "insider-open", secure=False)
    assert counts["queries"] >= 100 and counts["ticks_seen"] > 0, counts
    _same_mission(r, clean)
    ignored = {k: n for k, n in r.result["rejected"].items() if k.endswith("(query payload)")}
    # every kind of queryable saw forged requests, and read none of them
    for part in ("/robot/1/cmd ", "/robot/2/report ", "/robot/1/obs ", "/robot/1/log ", "/world/truth ",
                 "/coord/plan ", "/coord/map ", "/coord/done "):
        assert any(part in k for k in ignored), (part, sorted(ignored))
    assert sum(ignored.values()) >= 100, ignored
    print(f"insider (open): {counts}; ignored and counted by the nodes: {sum(ignored.values())}")


def test_a_secure_run_refuses_the_insider_at_the_router(tmp_path: Path, clean: lk.Run) -> None:
    r, counts = _with_insider(tmp_path, "insider-secure", secure=True)
    assert counts["queries"] >= 100 and counts["puts"] >= 10 and counts["ticks_seen"] > 0, counts
    assert counts["replies"] == 0, counts  # every request carried data: the router dropped each one
    _same_mission(r, clean)  # TLS and the policy change nothing of the mission either
    assert not any(k.endswith("(query payload)") for k in r.result["rejected"]), r.result["rejected"]
    assert all(p["exit_code"] == 0 for p in r.result["processes"]), r.result["processes"]
    print(f"insider (secure): {counts}")

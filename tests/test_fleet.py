"""``hysense fleet``: the fleet file is checked before anything starts, ``--check`` says what runs
where, ``--credentials`` splits the secrets by host, and a two-host fleet on loopback runs the same
mission as ``hysense run`` (issue 19, item 4; across namespaces: tests/test_fleet_netns.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hysense.launch.fleet_plan import FleetError, load_fleet
from tests import launchkit as lk
from tests.helpers import Children, child_env, free_port, run_id, wait_until

BASE = '''run = "{run}"
scenario = "{scenario}"
seed = 1
robots = 2
{extra}
[hosts.base]
listen = "tcp/0.0.0.0:{pa}"
address = "127.0.0.1"
world = true
coordinator = true

[hosts.robots]
listen = "tcp/127.0.0.1:{pb}"
connect = ["base"]
agents = [0, 1]
'''


def write(tmp: Path, text: str | None = None, run: str = "fleet-t", extra: str = "") -> Path:
    body = text if text is not None else BASE.format(run=run, scenario=lk.PAPER, extra=extra, pa=free_port(),
                                                     pb=free_port())
    p = tmp / "fleet.toml"
    p.write_text(body)
    return p


def hysense(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hysense.launch", *args], cwd=lk.REPO, capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONPATH=str(lk.REPO)))


@pytest.mark.parametrize("change, needle", [
    ({"run =": "name ="}, "unknown key 'name'"),
    ({"[hosts.robots]": "[hosts.robots]\nworld = true"}, "exactly one host with world = true"),
    ({'connect = ["base"]': 'connect = ["bsae"]'}, "'bsae': expected a host"),
    ({'connect = ["base"]': ""}, "not meshed"),
    ({'address = "127.0.0.1"\n': ""}, "hosts.base.address"),
    ({'listen = "tcp/127.0.0.1': 'listen = "tcp/127.0.0.1:x'}, "expected an endpoint"),
    ({"agents = [0, 1]": "agents = [0, 0]"}, "distinct robot ids"),
])
def test_a_bad_fleet_file_is_refused_with_what_was_expected(tmp_path: Path, change: dict[str, str],
                                                            needle: str) -> None:
    body = BASE.format(run="fleet-t", scenario=lk.PAPER, extra="", pa=7447, pb=7448)
    for old, new in change.items():
        assert old in body
        body = body.replace(old, new)
    with pytest.raises(FleetError, match=needle):
        load_fleet(write(tmp_path, body))


def test_every_robot_on_exactly_one_host(tmp_path: Path) -> None:
    assert load_fleet(write(tmp_path)).scenario().robots.count == 2
    body = (tmp_path / "fleet.toml").read_text().replace("robots = 2", "robots = 3")
    with pytest.raises(FleetError, match="each robot id 0..2 on exactly one host"):
        load_fleet(write(tmp_path, body)).scenario()


def test_check_says_what_runs_where_and_what_must_be_reachable(tmp_path: Path) -> None:
    fleet = write(tmp_path)
    pa = load_fleet(fleet).hosts["base"].listen.port
    r = hysense("fleet", str(fleet), "--check")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("fleet fleet-t: scenario paper") and "sha256" in lines[0] and "lockstep" in lines[0]
    assert any(x.startswith("host base:") and "runs world, coordinator" in x and "result.json" in x for x in lines)
    assert any(x.startswith("host robots:") and f"connects to base at tcp/127.0.0.1:{pa}" in x
               and "runs agents 0, 1" in x for x in lines)
    assert f"  tcp/127.0.0.1:{pa} (base's router) from robots" in lines
    # refusals: one line, exit 2, nothing started
    for args, needle in [(["--host", "nowhere"], "expected one of base, robots"),
                         (["--check", "--secure", str(tmp_path / "none")], "is open in a fleet that is secure")]:
        r = hysense("fleet", str(fleet), *args)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    bad = write(tmp_path, extra='set = ["planner.nope=1"]')
    r = hysense("fleet", str(bad), "--check")
    assert r.returncode == 2 and "planner.nope" in r.stderr, r.stderr


def secure(fleet: Path) -> Path:
    """The same fleet with TLS on every router (a secure fleet is secure as a whole)."""
    fleet.write_text(fleet.read_text().replace('listen = "tcp/', 'listen = "tls/'))
    return fleet


def test_credentials_then_check_with_secure(tmp_path: Path) -> None:
    fleet = write(tmp_path)
    r = hysense("fleet", str(fleet), "--credentials", str(tmp_path / "creds"))
    assert r.returncode == 2 and "hosts.base.listen" in r.stderr and "open in a fleet that is secure" in r.stderr
    fleet = secure(fleet)
    r = hysense("fleet", str(fleet), "--credentials", str(tmp_path / "creds"))
    assert r.returncode == 0, r.stderr
    creds = tmp_path / "creds"
    assert {p.name for p in creds.iterdir()} == {"base", "robots", "ca.pem"}  # (the CA's key is gone)
    assert {p.name for p in (creds / "robots").iterdir()} == \
        {f"{u}.{x}" for u in ("agent-0", "agent-1", "router-robots") for x in ("pem", "key")} | \
        {"agent-0.json5", "agent-1.json5", "router.json5", "usrpwd.txt", "ca.pem"}
    r = hysense("fleet", str(fleet), "--check", "--secure", str(creds))
    assert r.returncode == 0 and "--secure" in r.stdout.splitlines()[0], r.stderr
    # a secure fleet file started open, and a host whose mode differs, are refused
    r = hysense("fleet", str(fleet), "--check")
    assert r.returncode == 2 and "is secure in a fleet that is open" in r.stderr, r.stderr
    (tmp_path / "m").mkdir()
    mixed = write(tmp_path / "m", fleet.read_text().replace('listen = "tls/127.0.0.1', 'listen = "tcp/127.0.0.1'))
    r = hysense("fleet", str(mixed), "--check", "--secure", str(creds))
    assert r.returncode == 2 and "hosts.robots.listen" in r.stderr and "is open" in r.stderr, r.stderr
    # the files' mode and owner are checked
    key = creds / "robots" / "agent-1.key"
    key.chmod(0o644)
    r = hysense("fleet", str(fleet), "--check", "--secure", str(creds))
    assert r.returncode == 2 and "agent-1.key has mode 0644; expected 0600" in r.stderr, r.stderr
    key.chmod(0o600)
    (creds / "robots").chmod(0o755)
    r = hysense("fleet", str(fleet), "--check", "--secure", str(creds))
    assert r.returncode == 2 and "has mode 0755; expected 0700" in r.stderr, r.stderr
    (creds / "robots").chmod(0o700)
    (creds / "robots" / "agent-1.json5").unlink()
    r = hysense("fleet", str(fleet), "--host", "robots", "--secure", str(creds))
    assert r.returncode == 2 and "agent-1.json5 is missing" in r.stderr, r.stderr


@pytest.mark.e2e
@pytest.mark.parametrize("mode", ["open", "secure"])
def test_a_two_host_fleet_on_loopback_runs_the_same_mission_as_hysense_run(tmp_path: Path, mode: str) -> None:
    """Lockstep is deterministic: the same scenario and seed give the same trajectories, whether the
    processes share one router or sit behind two meshed ones, open or with TLS and the policy."""
    run = run_id("fl")
    fleet = write(tmp_path, run=run)
    extra: list[str] = []
    if mode == "secure":
        secure(fleet)
        assert hysense("fleet", str(fleet), "--credentials", str(tmp_path / "creds")).returncode == 0
        extra = ["--secure", str(tmp_path / "creds")]
    env = child_env()
    with Children() as kids:
        procs = {h: kids.spawn(["-m", "hysense.launch", "fleet", str(fleet), "--host", h, "--out", str(tmp_path / h),
                                "--quiet", "--no-record", "--timeout", "120", *extra], env=env)
                 for h in ("robots", "base")}
        assert wait_until(lambda: all(p.poll() is not None for p in procs.values()), 150.0, 0.1), \
            {h: kids.stderr(p)[-2000:] for h, p in procs.items()}
        assert {h: p.returncode for h, p in procs.items()} == {"robots": 0, "base": 0}, \
            {h: kids.stderr(p)[-2000:] for h, p in procs.items()}
        out = procs["base"].stdout.read().decode() if procs["base"].stdout else ""
    assert out.startswith("completed: goal reached"), out
    res = json.loads((tmp_path / "base" / "result.json").read_text())
    assert res["run_id"] == run and res["completed"] and res["lost_measurements"] == 0
    assert json.loads((tmp_path / "robots" / "scenario.json").read_text()) == \
        json.loads((tmp_path / "base" / "scenario.json").read_text())
    plain = lk.run([lk.PAPER, "--robots", "2", "--seed", "1", "--no-record"], tmp_path, "plain")
    assert plain.code == 0, plain
    assert res["trajectory_hash"] == plain.result["trajectory_hash"]
    assert res["classified"] == plain.result["classified"] and res["ticks"] == plain.result["ticks"]
    assert not lk.processes_of_run(run)

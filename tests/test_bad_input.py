"""Bad input is refused before anything starts: exit status 2, one line naming the item, no process.

Fault specs are parsed in one place (runtime.faults.parse_spec) that the launcher and every node use,
so a node started by hand refuses what the launcher refuses.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from hysense.launch.inputs import check_out_dir, parse_endpoint
from hysense.launch.supervisor import RestartPolicy
from hysense.runtime.faults import FaultSpecError, parse_spec
from tests import launchkit as lk
from tests.helpers import Children, free_endpoint, run_id

# (extra arguments of `hysense run`, a word the one line must contain)
BAD_FAULTS = [
    "delay:robot/*/report:nan", "delay:robot/*/report:inf", "delay:robot/*/report:-inf",
    "delay:robot/*/report:1e9", "delay:robot/*/report:-5", "delay:robot/*/report:1e400",
    "garbage:robot/*/cmd:nan", "garbage:robot/*/cmd:inf", "garbage:robot/*/cmd:1e12",
    "drop:robot/*/cmd:nan", "duplicate:coord/plan:1.5",
    "kill:agent:1@1.2.3", "kill:agent:1@nan", "kill:agent:1@inf", "kill:agent:x@3", "kill:coordinator@",
    "stop:world@3+inf", "stop:world@3+1.2.3", "stop:world@3", "kill:world@3+2",
]
BAD_ARGS: list[tuple[list[str], str]] = [
    *[(["--fault", f], f) for f in BAD_FAULTS],
    (["--restart", "agent=on-failure,cap=x"], "cap=x"),
    (["--restart", "agent=on-failure,cap=-1"], "cap=-1"),
    (["--restart", "agent=on-failure,delay=nan"], "delay=nan"),
    (["--restart", "agent=on-failure,delay=1.2.3"], "delay=1.2.3"),
    (["--restart", "agent=on-failure,cap"], "cap"),
    (["--restart", "agent"], "ROLE=POLICY"),
    (["--restart", "planner=never"], "planner"),
    (["--listen", "garbage"], "--listen"),
    (["--listen", "tcp/127.0.0.1:notaport"], "notaport"),
    (["--listen", "tcp/127.0.0.1:99999"], "99999"),
    (["--listen", "tcp/:7447"], "--listen"),
    (["--listen", "carrier-pigeon/127.0.0.1:7447"], "--listen"),
    (["--connect", "tcp/127.0.0.1"], "--connect"),
]


@pytest.mark.parametrize("spec", BAD_FAULTS)
def test_the_shared_parser_refuses_each_malformed_number(spec: str) -> None:
    with pytest.raises(FaultSpecError) as exc:
        parse_spec(spec, 3)
    msg = str(exc.value)
    assert spec in msg and "\n" not in msg and "expected" in msg, msg


def test_the_shared_parser_reads_good_specs_exactly() -> None:
    f = parse_spec("stop:agent:2@4.5+1.25", 3)
    assert (f.kind, f.role, f.node_id, f.at, f.duration) == ("stop", "agent", "2", 4.5, 1.25)
    f = parse_spec("delay:robot/*/report:10", 3)
    assert (f.kind, f.key, f.value) == ("delay", "robot/*/report", 10.0)
    assert parse_spec("garbage:robot/0/cmd:200", 3).value == 200.0
    assert parse_spec("kill:coordinator@5.6", 3).at == 5.6
    assert math.isfinite(parse_spec("delay:coord/plan:1e3", 3).value or math.nan)


def test_restart_policies_parse_and_refuse() -> None:
    pol = RestartPolicy.parse("on-failure,delay=0.25,cap=5")
    assert (pol.mode, pol.delay, pol.cap) == ("on-failure", 0.25, 5)
    for bad in ("on-failure,cap=x", "on-failure,cap=2.5", "on-failure,delay=inf", "on-failure,delay=-1",
                "on-failure,speed=3", "sometimes"):
        with pytest.raises(ValueError, match="restart policy"):
            RestartPolicy.parse(bad)


def test_endpoints_parse_and_refuse() -> None:
    assert parse_endpoint("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert parse_endpoint("tcp/[::1]:7447") == ("tcp", "::1", 7447)
    for bad in ("garbage", "tcp/127.0.0.1", "tcp/127.0.0.1:0", "tcp/::1:7447", "tcp/a b:1", "xyz/h:1"):
        with pytest.raises(ValueError, match="expected PROTO/HOST:PORT"):
            parse_endpoint(bad)


def test_out_directories_that_cannot_be_made_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "a-file"
    f.write_text("x")
    for out in (f, f / "run", f / "deeper" / "run"):
        with pytest.raises(ValueError, match="not a directory"):
            check_out_dir(out)
    check_out_dir(tmp_path / "new" / "run")  # makeable: accepted, and nothing made by the check
    assert not (tmp_path / "new").exists()
    with pytest.raises(ValueError, match="not writable"):
        check_out_dir(Path("/proc/self/run"))  # a virtual file system: not writable, root or not
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):  # (root writes a read-only directory: permissions cannot refuse it)
            with pytest.raises(ValueError, match="not writable"):
                check_out_dir(ro / "run")
    finally:
        ro.chmod(0o700)


def test_each_bad_input_exits_2_with_one_line_and_starts_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from hysense.launch import cli
    from tests.helpers import forbid_processes

    started = forbid_processes(monkeypatch)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a directory")
    cases = [*BAD_ARGS, (["--out", str(blocker / "run")], "not a directory"),
             (["--out", "/proc/self/hysense-run"], "not writable")]
    for extra, needle in cases:
        run = lk.unique_run_id("bad")
        out = tmp_path / run
        argv = ["run", lk.PAPER, "--robots", "3", "--run-id", run, "--quiet", *extra]
        if "--out" not in extra:
            argv += ["--out", str(out)]
        code = cli.main(argv)
        err = capsys.readouterr().err
        assert code == 2, (extra, err)
        lines = [x for x in err.strip().splitlines() if x]
        assert len(lines) == 1 and needle in lines[0], (extra, err)
        assert not started and not out.exists(), f"{extra}: a refused run must start nothing"
    assert blocker.read_text() == "a file, not a directory"


def test_a_node_refuses_a_malformed_launcher_spec_too() -> None:
    """The nodes parse every kind with the launcher's parser: a kill spec with a bad time is refused."""
    with Children() as kids:
        p = kids.spawn(["-m", "hysense.world", "--run", run_id(), "--scenario", lk.PAPER, "--connect", free_endpoint(),
                        "--no-record", "--fault", "kill:agent:1@1.2.3"])
        assert p.wait(30.0) == 2, kids.stderr(p)
        assert "kill:agent:1@1.2.3" in kids.stderr(p) and "not a number" in kids.stderr(p)

"""``hysense run`` as a newcomer meets it: ``--condition`` takes a sweep condition, the summary line
says η (efficiency), and the progress line's last refresh is the scored result, with the share of
the time limit reached."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from hysense.launch.conditions import CONDITIONS, condition_args
from tests import launchkit


def test_condition_sets_what_the_sweep_sets_and_the_last_progress_line_is_the_result(tmp_path: Path) -> None:
    run_id = launchkit.unique_run_id("cond")
    out = tmp_path / run_id
    argv = [sys.executable, "-m", "hysense.launch", "run", launchkit.PAPER, "--condition", "info-unknown", "--robots",
            "2",
            "--seed", "3", "--set", "world.time_limit=3", "--set", "world.step_timeout=30", "--no-record",
            "-o", str(out), "--run-id", run_id]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            cwd=launchkit.REPO)
    r = launchkit.finish(proc, out, run_id, timeout=300)
    launchkit.assert_no_orphans(r)
    res = json.loads((out / "result.json").read_text())
    want = dict(zip(condition_args("info-unknown")[::2], condition_args("info-unknown")[1::2], strict=True))
    assert (res["policy"], res["known_targets"], res["known_obstacles"], res["assignment"]) == (
        want["--policy"], want["--known-targets"], want["--known-obstacles"], want["--assignment"])
    assert CONDITIONS["info-unknown"]["known-targets"] == "none"
    summary = next(ln for ln in r.stdout.splitlines() if ln.startswith(("completed", "FAILED")))
    assert f"η={res['eta']:.4f} (efficiency" in summary and "eta=" not in summary
    last = [ln for ln in r.stderr.replace("\r", "\n").splitlines() if ln.startswith("sim ")][-1]
    assert f"classified {res['classified']}/{res['goal']}" in last
    assert f"distance {res['distance']:.1f} m" in last and f"η={res['eta']:.3f}" in last
    share = round(100 * min(res["sim_time"], 3.0) / 3.0)
    assert re.search(rf"\(\s*{share} % of 3 s\)", last), last


def test_condition_contradicted_by_an_option_is_bad_input() -> None:
    r = subprocess.run([sys.executable, "-m", "hysense.launch", "run", launchkit.PAPER, "--condition", "info-known",
                        "--known-targets", "none"], capture_output=True, text=True, timeout=60, cwd=launchkit.REPO)
    assert r.returncode == 2 and r.stderr.strip() == (
        "hysense: --condition info-known sets --known-targets all; --known-targets none contradicts it")


def test_version() -> None:
    r = subprocess.run([sys.executable, "-m", "hysense.launch", "--version"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and re.fullmatch(r"hysense \d+\.\d+\.\d+\S*\n", r.stdout)

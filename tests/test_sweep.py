"""Sweep orchestration against fake runs (a unit test of aggregation and resuming, not a claim that
the system runs), plus the real subprocess path for a run that is refused or overstays."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest

from hysense.launch import cli, cli_run, sweep, sweep_run
from hysense.launch.conditions import GREEDY_CAP
from hysense.launch.sweep import CONDITION_SETS, CONDITIONS, Job, build_jobs, resolve_conditions

REPO = Path(__file__).resolve().parent.parent
PAPER = str(REPO / "scenarios" / "paper.toml")

# synthetic η per condition (the true means of the fake runs)
FAKE_ETA = {"info-known": 0.045, "info-unknown": 0.038, "info-flat": 0.022, "explore-only": 0.015,
            "random-assignment": 0.020}


def fake_result(
    job: Job, completed: bool = True, eta: float | None = None, reason: str = "goal reached"
) -> dict:
    e = FAKE_ETA[job.condition] * (1 + 0.05 * (job.seed % 3)) if eta is None else eta
    return {
        "completed": completed,
        "eta": e,
        "W1": 6,
        "W0": 0,
        "classified": 6,
        "wrong": 0,
        "collisions": 0,
        "distance": 6 / e,
        "sim_time": 300.0 + job.seed,
        "wall_time": 12.0,
        "reason": reason,
        "seed": job.seed,
    }


class FakeRunner:
    """Writes result.json as ``hysense run`` would and returns its exit status."""

    def __init__(
        self,
        fail: set[tuple[str, int]] = frozenset(),
        crash: set[tuple[str, int]] = frozenset(),
        hang: set[tuple[str, int]] = frozenset(),
    ):
        self.calls: list[tuple[str, int]] = []
        self.fail, self.crash, self.hang = fail, crash, hang

    def __call__(self, job: Job) -> int:
        key = (job.condition, job.seed)
        self.calls.append(key)
        assert job.run_dir.is_dir() and not (job.run_dir / "result.json").exists()  # a clean run directory
        if key in self.crash:
            (job.run_dir / "sweep.log").write_text(
                "Traceback …\nhysense: scenario.json: world.dt: expected > 0\n"
            )
            return 2
        if key in self.hang:  # as hysense run scores a world that stopped ticking: no truth, exit 1
            res = {
                "completed": False,
                "reason": "wall-clock timeout after 600 s (sim time 20.2 s)",
                "eta": 0.0,
                "W1": 0,
                "wrong": 3,
                "classified": 3,
                "distance": 0.0,
                "collisions": None,
                "true_classes": {},
            }
            (job.run_dir / "result.json").write_text(json.dumps(res))
            return 1
        failed = key in self.fail
        res = fake_result(
            job,
            completed=not failed,
            eta=0.004 if failed else None,
            reason="the time limit of 900 s passed with 2/6 targets classified" if failed else "goal",
        )
        (job.run_dir / "result.json").write_text(json.dumps(res))
        return 1 if failed else 0


def run_cli(argv: list[str]) -> int:
    return cli.main(argv)


def test_conditions_resolve_and_are_valid_run_options(tmp_path: Path) -> None:
    assert resolve_conditions("table1") == ["info-known", "info-unknown", "info-flat", "explore-only",
                                            "random-assignment"]
    assert resolve_conditions("all") == list(CONDITIONS)
    assert set(CONDITION_SETS["all"]) >= {"lawnmower", "greedy-nearest", "info-hungarian"}
    assert resolve_conditions("lawnmower, random-assignment") == ["lawnmower", "random-assignment"]
    assert resolve_conditions("random-known") == ["random-assignment"]  # the old name still works
    with pytest.raises(ValueError, match="unknown condition 'nope'"):
        resolve_conditions("info-known,nope")
    parser = cli.build_parser()
    jobs = build_jobs(PAPER, [3, 4], list(CONDITIONS), tmp_path, robots=2, overrides=["world.time_limit=60"])
    assert [(j.condition, j.seed) for j in jobs[:2]] == [("info-known", 3), ("info-unknown", 3)]  # seed-major
    assert len({j.run_dir for j in jobs}) == len(jobs)
    for j in jobs:
        a = parser.parse_args(["run", *j.args])  # every condition is a set of real `hysense run` options
        want = CONDITIONS[j.condition]
        assert (a.policy, a.known_targets, a.known_obstacles, a.assignment) == (
            want["policy"],
            want["known-targets"],
            want["known-obstacles"],
            want["assignment"],
        )
        assert (a.seed, a.robots, a.quiet, a.set, Path(a.out)) == (
            j.seed,
            2,
            True,
            [*([want["set"]] if "set" in want else []), "world.time_limit=60"],  # the sweep's --set last: it wins
            j.run_dir,
        )
        scen = cli_run.scenario_from_args(a)  # and the scenario accepts them
        assert scen.mission.policy == want["policy"] and scen.robots.count == 2
        assert scen.known_target_ids() == ([] if want["known-targets"] == "none" else list(range(12)))
    # the three paper rows differ only in what Table I varies
    assert CONDITIONS["info-known"] == dict(CONDITIONS["info-unknown"], **{"known-targets": "all"})
    assert CONDITIONS["info-known"] == dict(CONDITIONS["random-assignment"], policy="info")
    assert CONDITIONS["info-known"] == dict(CONDITIONS["info-flat"], policy="info")  # the ablation changes V only


def test_sweep_aggregates_runs_and_writes_every_output(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runner = FakeRunner(fail={("info-unknown", 2)}, crash={("random-assignment", 3)})
    monkeypatch.setattr(sweep, "launch_run", runner)
    out = tmp_path / "sw"
    code = run_cli(["sweep", PAPER, "--seeds", "5", "--first-seed", "1", "--out", str(out), "--quiet"])
    assert code == 1  # an error row is reported in the exit status
    assert len(runner.calls) == 25  # 5 seeds × the 5 conditions of table1
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 25
    assert [r["condition"] for r in rows[:5]] == ["info-known"] * 5  # grouped by condition, seeds in order
    assert [int(r["seed"]) for r in rows[:5]] == [1, 2, 3, 4, 5]
    bad = {(r["condition"], int(r["seed"])): r for r in rows if r["status"] != "ok"}
    assert set(bad) == {("info-unknown", 2), ("random-assignment", 3)}
    assert bad[("info-unknown", 2)]["status"] == "failed" and bad[("info-unknown", 2)]["exit_code"] == "1"
    assert bad[("random-assignment", 3)]["status"] == "error" and "world.dt" in bad[("random-assignment", 3)]["reason"]

    s = json.loads((out / "summary.json").read_text())
    c = s["conditions"]
    assert set(c) == {"info-known", "info-unknown", "info-flat", "explore-only", "random-assignment"}
    for name in c:
        assert {
            "eta_mean",
            "eta_ci",
            "success",
            "collisions",
            "wrong",
            "distance_mean",
            "eta_std",
            "sim_time_mean",
            "n",
        } <= set(c[name])
    assert c["info-known"]["n"] == 5 and c["info-known"]["success"] == 1.0
    assert c["info-unknown"]["n"] == 5 and c["info-unknown"]["success"] == pytest.approx(
        0.8
    )  # η still counts
    assert c["random-assignment"]["n"] == 4 and c["random-assignment"]["errors"] == 1
    eta = {k: [fake_result(Job(k, sd, Path(), (), 1.0))["eta"] for sd in range(1, 6)] for k in FAKE_ETA}
    eta["info-unknown"][1] = 0.004
    assert s["baseline"] == "info-flat"  # the paper's row 3 is the default baseline where it is swept
    mean_flat = sum(eta["info-flat"]) / 5
    assert c["info-known"]["eta_mean"] == pytest.approx(sum(eta["info-known"]) / 5)
    assert s["ratios"]["info-known"] == pytest.approx(sum(eta["info-known"]) / 5 / mean_flat)
    assert s["ratios"]["info-flat"] == pytest.approx(1.0)
    assert s["p_values"]["info-flat"] is None
    assert s["p_values"]["info-known"] == pytest.approx(2 / 32)  # 5 paired seeds, all positive: exact p
    assert s["prior_differs"] == {"info-unknown": "known targets: none (baseline all)"}  # the fakes share W0
    assert s["meta"]["seeds"] == [1, 2, 3, 4, 5] and s["meta"]["executed"] == 25
    assert sum(s["meta"]["run_code_versions"].values()) == 25  # every run records the code it ran
    assert s["errors"][0]["condition"] == "random-assignment"

    table = (out / "table.md").read_text()
    assert "| info-known | 5 |" in table and "| random-assignment | 4 (+1 error) |" in table
    assert "0.043" in table and "Error rows" in table and "random-assignment seed 3: exit 2" in table
    png = (out / "eta.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_resume_skips_finished_runs_and_reruns_the_rest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "sw"
    argv = [
        "sweep",
        PAPER,
        "--seeds",
        "2",
        "--out",
        str(out),
        "--quiet",
        "--conditions",
        "info-known,random-assignment",
    ]
    first = FakeRunner(crash={("random-assignment", 1)}, hang={("info-known", 1)})
    monkeypatch.setattr(sweep, "launch_run", first)
    assert run_cli(argv) == 1
    assert len(first.calls) == 4
    s = json.loads((out / "summary.json").read_text())
    assert [(e["condition"], e["seed"]) for e in s["errors"]] == [("info-known", 1), ("random-assignment", 1)]
    assert "not scored (the world gave no truth)" in s["errors"][0]["reason"]
    assert s["conditions"]["info-known"]["n"] == 1  # the unscored run's η = 0 does not count

    # a run in which a process crashed (no fault injected) is not an outcome of the policy either
    rd = out / "runs" / "random-assignment" / "s0"
    res = json.loads((rd / "result.json").read_text())
    crashed = dict(
        res, completed=False, events=[{"what": "event", "text": "agent-1 (pid 9) exited with code 1"}]
    )
    (rd / "result.json").write_text(json.dumps(crashed))
    row = sweep_run.row_for(build_jobs(PAPER, [0], ["random-assignment"], out)[0], 1)
    assert row.status == "error" and "a process crashed: agent-1" in row.reason
    (rd / "result.json").write_text(json.dumps(dict(crashed, faults=[{"spec": "kill:agent:1@5"}])))
    assert sweep_run.row_for(build_jobs(PAPER, [0], ["random-assignment"], out)[0], 1).status == "failed"  # injected
    (rd / "result.json").write_text(json.dumps(res))

    again = FakeRunner()
    monkeypatch.setattr(sweep, "launch_run", again)
    assert run_cli(argv) == 0
    assert again.calls == [("info-known", 1), ("random-assignment", 1)]  # only the error rows run again
    s = json.loads((out / "summary.json").read_text())
    assert s["meta"]["cached"] == 2 and s["conditions"]["random-assignment"]["n"] == 2 and not s["errors"]

    # an interrupted run's result is not a measurement: it runs again
    rd = out / "runs" / "info-known" / "s0"
    res = json.loads((rd / "result.json").read_text())
    (rd / "result.json").write_text(json.dumps(dict(res, completed=False, reason="interrupted by SIGINT")))
    third = FakeRunner()
    monkeypatch.setattr(sweep, "launch_run", third)
    assert run_cli(argv) == 0
    assert third.calls == [("info-known", 0)]

    # other arguments (another robot count) are another experiment: everything runs again
    fourth = FakeRunner()
    monkeypatch.setattr(sweep, "launch_run", fourth)
    assert run_cli([*argv, "--robots", "2"]) == 0
    assert len(fourth.calls) == 4

    forced = FakeRunner()
    monkeypatch.setattr(sweep, "launch_run", forced)
    assert run_cli([*argv, "--robots", "2", "--force"]) == 0
    assert len(forced.calls) == 4


def test_bad_input_is_refused_before_any_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    runner = FakeRunner()
    monkeypatch.setattr(sweep, "launch_run", runner)
    out = str(tmp_path / "sw")
    assert run_cli(["sweep", PAPER, "--seeds", "2", "--out", out, "--conditions", "table2"]) == 2
    assert "--conditions" in capsys.readouterr().err
    assert run_cli(["sweep", PAPER, "--seeds", "0", "--out", out]) == 2
    assert run_cli(["sweep", PAPER, "--seeds", "2", "--out", out, "--set", "world.dt=-1"]) == 2
    assert "world.dt" in capsys.readouterr().err
    assert run_cli(["sweep", str(tmp_path / "missing.toml"), "--seeds", "2", "--out", out]) == 2
    assert runner.calls == [] and not (tmp_path / "sw").exists()


def test_a_refused_run_is_an_error_row(tmp_path: Path) -> None:
    """The real subprocess path: ``hysense run`` refuses the input (exit 2) → an error row with its reason."""
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[world]\ndt = -1.0\n')
    job = build_jobs(str(bad), [0], ["info-known"], tmp_path)[0]
    row = sweep_run.execute(job, sweep_run.launch_run)
    assert row.status == "error" and row.exit_code == 2
    assert "world.dt" in row.reason
    assert json.loads((job.run_dir / "sweep.json").read_text())["exit_code"] == 2
    assert sweep_run.cached_row(job) is None


def test_a_run_that_overstays_is_stopped_and_reaped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sweep_run, "KILL_GRACE", 2.0)
    job = Job("info-known", 0, tmp_path / "r", (), timeout=0.5)
    code = sweep_run.launch_run(
        job, argv=[sys.executable, "-c", "import time; print('working', flush=True); time.sleep(120)"]
    )
    assert code < 0
    assert not sweep_run._LIVE  # nothing left behind
    row = sweep_run.row_for(job, code)
    assert row.status == "error" and "signal" in row.reason and "working" in row.reason


def test_runs_execute_a_snapshot_of_the_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    code, digest, scen = sweep.snapshot_code(tmp_path / "code", PAPER)
    assert (code / "hysense" / "launch" / "__main__.py").exists()
    assert (code / "hysense" / "runtime" / "scenario.py").exists()
    assert not list(code.rglob("__pycache__"))
    assert scen == code / "scenarios" / "paper.toml" and scen.read_text() == Path(PAPER).read_text()
    # the run executes the copy, not the working tree: mark the copy and look for the mark
    main = code / "hysense" / "launch" / "__main__.py"
    main.write_text("print('running the snapshot', flush=True)\n" + main.read_text())
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[world]\ndt = -1.0\n')
    job = build_jobs(str(bad), [0], ["info-known"], tmp_path / "sw", code=code, code_id="x snapshot y")[0]
    row = sweep_run.execute(job, sweep_run.launch_run)
    assert row.status == "error" and row.exit_code == 2
    assert "running the snapshot" in (job.run_dir / "sweep.log").read_text()
    assert json.loads((job.run_dir / "sweep.json").read_text())["code_version"] == "x snapshot y"
    again = sweep.snapshot_code(tmp_path / "code", PAPER)  # a new snapshot replaces the old copy
    assert "running the snapshot" not in main.read_text() and len(again[1]) == len(digest) == 12

    seen: list[Path | None] = []

    def runner(j: Job) -> int:
        seen.append(j.code)
        (j.run_dir / "result.json").write_text(json.dumps(fake_result(j)))
        return 0

    monkeypatch.setattr(sweep, "launch_run", runner)
    out = tmp_path / "sw2"
    argv = ["sweep", PAPER, "--seeds", "1", "--out", str(out), "--quiet", "--conditions", "info-known"]
    assert run_cli(argv) == 0
    assert seen == [(out / "code").resolve()]
    meta = json.loads((out / "summary.json").read_text())["meta"]
    assert "snapshot" in meta["code_version"]
    assert run_cli([*argv, "--no-snapshot", "--force"]) == 0
    assert seen[-1] is None


def test_a_lockstep_run_that_held_a_tick_is_not_a_measurement(tmp_path: Path) -> None:
    job = build_jobs(PAPER, [0], ["info-known"], tmp_path)[0]
    res = dict(fake_result(job), mode="lockstep", held_ticks=0, faults=[])
    assert sweep_run._unscored(res) is None
    res["held_ticks"] = 2
    assert "held commands" in (sweep_run._unscored(res) or "")
    assert sweep_run._unscored(dict(res, mode="realtime")) is None  # realtime never waits: nothing to hold


BUDGET = str(REPO / "scenarios" / "budget.toml")
FAKE_SCORE = {"greedy-nearest": 6.0, "greedy-capped": 8.0, "info-flat": 10.0}


def budget_result(job: Job) -> dict:
    """A budget run's result.json: score, η and a curve that reaches the fake score at the budget, 100 m."""
    s = FAKE_SCORE.get(job.condition, 5.0) + (job.seed % 3)
    wrong = 1
    confirmed = int(s) + wrong
    curve = [[0, 0.0, 0, 0, 50.0], [100, 60.0, confirmed // 2, 0, 40.0], [300, 100.2, confirmed, wrong, 30.0]]
    return dict(fake_result(job, eta=0.01 * s), score=float(confirmed - wrong), confirmed=confirmed, wrong=wrong,
                wrong_cost=1.0, budget={"distance": 100.0, "time": None}, curve=curve, distance=100.3,
                reason="budget spent")


def test_a_budget_sweep_reports_the_score_with_eta_beside_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[Job] = []

    def runner(job: Job) -> int:
        calls.append(job)
        (job.run_dir / "result.json").write_text(json.dumps(budget_result(job)))
        return 0

    monkeypatch.setattr(sweep, "launch_run", runner)
    out = tmp_path / "sw"
    code = run_cli(["sweep", BUDGET, "--seeds", "4", "--first-seed", "100", "--out", str(out), "--quiet",
                    "--conditions", "greedy-nearest,greedy-capped,info-flat", "--baseline", "greedy-capped",
                    "--no-snapshot", "--set", "world.step_timeout=30"])
    assert code == 0
    capped = next(j for j in calls if j.condition == "greedy-capped")
    args = list(capped.args)
    assert args[args.index("--set") + 1] == f"coordinator.max_reads={GREEDY_CAP}"
    s = json.loads((out / "summary.json").read_text())
    assert s["metric"] == "score" and s["baseline"] == "greedy-capped" and "Holm" in s["p_correction"]
    mean = {c: sum(FAKE_SCORE[c] + (sd % 3) for sd in range(100, 104)) / 4 for c in FAKE_SCORE}
    for c in FAKE_SCORE:
        assert s["conditions"][c]["score_mean"] == pytest.approx(mean[c])
        assert s["conditions"][c]["eta_mean"] == pytest.approx(0.01 * mean[c])
        assert s["ratios"][c] == pytest.approx(mean[c] / mean["greedy-capped"])
        assert s["eta"]["ratios"][c] == pytest.approx(mean[c] / mean["greedy-capped"])
        # the mean curve on [0, 100 m] ends at the mean score (the last row, 0.2 m past the budget, counts at
        # it); the area by hand: 0 up to 60 m, then half the confirmed targets up to 100 m
        cv = s["curves"][c]
        assert cv["distance"][0] == 0.0 and cv["distance"][-1] == 100.0 and cv["mean"][-1] == pytest.approx(mean[c])
        area = [((int(FAKE_SCORE[c] + sd % 3) + 1) // 2) * 40 / 100 for sd in range(100, 104)]
        assert s["conditions"][c]["curve_area_mean"] == pytest.approx(sum(area) / 4)
    assert s["p_values"]["greedy-capped"] is None and s["p_values"]["info-flat"] == pytest.approx(2 / 16)
    assert s["p_holm"]["info-flat"] == pytest.approx(min(1.0, 2 * s["p_values"]["info-flat"]))
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {"score", "confirmed", "curve_area", "eta"} <= set(rows[0])
    assert float(rows[0]["score"]) == FAKE_SCORE["greedy-nearest"] + 100 % 3
    table = (out / "table.md").read_text()
    assert "score mean ± sd" in table and "p (Holm)" in table and "η mean" in table
    for png in ("eta.png", "score.png", "curve.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_condition_is_valid_on_the_budget_scenario(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sweep, "launch_run", lambda job: (job.run_dir / "result.json").write_text(
        json.dumps(budget_result(job))) and 0)
    out = tmp_path / "all"
    assert run_cli(["sweep", BUDGET, "--seeds", "1", "--out", str(out), "--quiet", "--conditions", "all",
                    "--no-snapshot", "--no-record"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["conditions"]) == set(CONDITIONS) and "greedy-capped" in s["conditions"]


def test_variants_are_conditions_of_the_sweeps_own_on_the_same_seeds(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[Job] = []

    def runner(job: Job) -> int:
        calls.append(job)
        (job.run_dir / "result.json").write_text(json.dumps(budget_result(job)))
        return 0

    monkeypatch.setattr(sweep, "launch_run", runner)
    out = tmp_path / "var"
    assert run_cli(["sweep", BUDGET, "--seeds", "2", "--first-seed", "100", "--out", str(out), "--quiet",
                    "--no-snapshot", "--conditions", "greedy-nearest", "--baseline", "cap1",
                    "--variant", "cap1=greedy-nearest:coordinator.max_reads=1",
                    "--variant", "cap3t9=greedy-capped:coordinator.max_reads=3:coordinator.tau=0.9"]) == 0
    assert sorted({j.condition for j in calls}) == ["cap1", "cap3t9", "greedy-nearest"] and len(calls) == 6
    parser = cli.build_parser()
    for j in calls:
        a = parser.parse_args(["run", *j.args])
        sc = cli_run.scenario_from_args(a)
        assert a.policy == "greedy-nearest" and (j.run_dir.parent.name == j.condition)
        assert (sc.coordinator.max_reads, sc.coordinator.tau) == {
            "greedy-nearest": (None, 0.95), "cap1": (1, 0.95), "cap3t9": (3, 0.9)}[j.condition]
    s = json.loads((out / "summary.json").read_text())
    assert s["baseline"] == "cap1" and set(s["conditions"]) == {"greedy-nearest", "cap1", "cap3t9"}
    assert s["meta"]["variants"]["cap1"]["set"] == ["coordinator.max_reads=1"]
    # a bad variant, or a bad override in one, is refused before anything runs
    for bad in ("cap1", "x=nope:coordinator.max_reads=1", "greedy-nearest=greedy-nearest:coordinator.tau=0.9",
                "y=greedy-nearest", "z=greedy-nearest:coordinator.max_reads=0"):
        n = len(calls)
        assert run_cli(["sweep", BUDGET, "--seeds", "1", "--out", str(tmp_path / "bad"), "--quiet", "--no-snapshot",
                        "--conditions", "greedy-nearest", "--variant", bad]) == 2, bad
        assert len(calls) == n

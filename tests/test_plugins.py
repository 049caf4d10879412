"""Policies as plug-ins: the registry (runtime/policies.py) finds a policy of another installed package
through the entry-point group ``hysense.policies``, refuses a broken one with one line naming its entry
point, and a sweep runs it beside a built-in with every process (launcher, coordinator, agents) finding it.

The example package is tests/plugin_pkg, installed once per module with pip into a temporary target
directory that is put on this process's path and, through PYTHONPATH, on its children's."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hysense.coordinator.core import Coordinator
from hysense.launch import cli
from hysense.launch.conditions import CONDITIONS, with_policies
from hysense.runtime import policies
from hysense.runtime.cfgparse import ScenarioError
from hysense.runtime.scenario import load_scenario
from tests.helpers import forbid_processes
from tests.test_coord_core import report

REPO = Path(__file__).resolve().parent.parent
PAPER = str(REPO / "scenarios" / "paper.toml")
PKG = Path(__file__).resolve().parent / "plugin_pkg"


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/plugin_pkg installed by pip (offline: no index, no build isolation) into a fresh directory."""
    root = tmp_path_factory.mktemp("plugin")
    src = root / "src"
    shutil.copytree(PKG, src)  # the build writes into its source tree: not into tests/
    target = root / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
                    "--no-index", "--no-build-isolation", "--target", str(target), str(src)],
                   check=True, timeout=300, capture_output=True)
    return target


@pytest.fixture
def installed(plugin_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The plug-in on this process's path and on its children's; the registry's cache emptied before and after."""
    monkeypatch.syspath_prepend(str(plugin_dir))
    monkeypatch.setenv("PYTHONPATH", str(plugin_dir))
    policies._LOADED.clear()
    yield plugin_dir
    policies._LOADED.clear()


def test_built_in_policies_resolve_and_docs_hold_their_table() -> None:
    for p in policies.BUILTIN:
        assert p.problem() is None, p.name
        for ref in (p.rule, p.plan_value):
            if ref is not None:
                assert callable(policies.resolve(ref, p.name)), p.name
    assert policies.get("random") is policies.get("random-assignment")
    text = (REPO / "docs" / "SCENARIO.md").read_text()
    start = "<!-- policies table: made by runtime.policies.policy_table -->\n"
    end = "<!-- end of the policies table -->"
    assert start in text and end in text
    assert text.split(start, 1)[1].split(end, 1)[0] == policies.policy_table()


def test_an_unknown_policy_lists_the_known_ones() -> None:
    with pytest.raises(policies.PolicyError) as exc:
        policies.get("greedy")
    assert all(n in str(exc.value) for n in ("info-tau", "greedy-nearest", "lawnmower"))
    with pytest.raises(ScenarioError) as sexc:
        load_scenario(PAPER, overrides=['mission.policy="greedy"'])
    assert sexc.value.field == "mission.policy" and "greedy-nearest" in str(sexc.value)


def test_the_registry_finds_a_plugin_by_its_entry_point(installed: Path) -> None:
    names = policies.names()
    assert {"value-per-metre", "broken-import", "broken-shape"} <= set(names)
    assert names[: len(policies.BUILTIN)] == [p.name for p in policies.BUILTIN]
    p = policies.get("value-per-metre")
    assert p.ordering == "value" and dict(p.params) == {"offset": 2.0}
    assert "value-per-metre = hysense_example_policy:POLICY" in p.source
    # a policy's name is a sweep condition too, a plug-in's as a built-in's that is no condition
    table = with_policies(["info", "value-per-metre", "info-known"], dict(CONDITIONS))
    assert table["value-per-metre"]["policy"] == "value-per-metre" and table["info"]["policy"] == "info"
    assert table["info-known"] == CONDITIONS["info-known"]


@pytest.mark.parametrize("name,says", [
    ("broken-import", "cannot be loaded: ModuleNotFoundError"),
    ("broken-shape", "expected a runtime.policies.Policy, got function"),
])
def test_a_broken_plugin_is_refused_in_one_line_naming_its_entry_point(installed: Path, name: str, says: str,
                                                                       monkeypatch: pytest.MonkeyPatch,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(policies.PolicyError) as exc:
        policies.get(name)
    msg = str(exc.value)
    assert says in msg and f"entry point {name} = hysense_example_policy" in msg and "\n" not in msg
    started = forbid_processes(monkeypatch)
    assert cli.main(["run", PAPER, "--policy", name, "--no-record"]) == 2
    err = capsys.readouterr().err.strip()
    assert started == [] and len(err.splitlines()) == 1 and f"entry point {name} =" in err and says in err


def test_plugin_parameters_are_checked_and_reach_the_coordinator(installed: Path) -> None:
    pol = 'mission.policy="value-per-metre"'
    for bad, field in (("policy.offset=\"far\"", "policy.offset"), ("policy.ofset=1", "policy.ofset")):
        with pytest.raises(ScenarioError) as exc:
            load_scenario(PAPER, overrides=[pol, bad])
        assert exc.value.field == field
    with pytest.raises(ScenarioError):  # a built-in has no [policy] parameters
        load_scenario(PAPER, overrides=["policy.offset=1"])
    sc = load_scenario(PAPER, seed=0, overrides=[pol, "policy.offset=4"])
    assert dict(sc.policy_params) == {"offset": 4.0}
    assert dict(load_scenario(PAPER, overrides=[pol]).policy_params) == {"offset": 2.0}
    # what the launcher writes for its children (scenario.json) reads back with the same parameters
    back = load_scenario_from_dict(sc.to_dict(), installed.parent)
    assert back.policy_params == sc.policy_params and back.mission.policy == "value-per-metre"

    c = Coordinator(sc.public(), incarnation=1)
    poses = [(4.0, 2.0, 0.0), (45.0, 6.0, 0.0), (30.0, 40.0, 0.0)]
    for r, p in enumerate(poses):
        c.on_robot_joined(r, 1)
        c.on_report(report(r, 0, p))
    plan = c.make_plan(0)
    assert plan.assignments == _greedy_by_rate(c, poses, offset=4.0)
    assert sorted(len(ts) for ts in plan.assignments.values()) == [1, 1, 1]


def load_scenario_from_dict(d: dict, where: Path):  # -> Scenario
    path = where / "scenario.json"
    path.write_text(json.dumps(d))
    return load_scenario(path)


def _greedy_by_rate(c: Coordinator, poses: list[tuple[float, float, float]], offset: float) -> dict[int, list[int]]:
    """The example rule written out on its own: repeatedly the free (robot, target) pair of highest
    V / (d + offset), d the distance from the robot to the target's polygon (0 inside)."""
    from hysense.runtime.geometry import point_polygon_distance

    cands = c.reg.candidates()
    def d(p: tuple[float, float, float], j: int) -> float:
        return float(point_polygon_distance(np.asarray(c.reg.targets[j].polygon), np.array([p[:2]]))[0])

    rate = {(r, j): c.view(j).value / (d(p, j) + offset) for r, p in enumerate(poses) for j in cands}
    out: dict[int, list[int]] = {r: [] for r in range(len(poses))}
    while True:
        free = [(v, -r, -j) for (r, j), v in rate.items() if not out[r] and all(j not in t for t in out.values())]
        if not free:
            return out
        v, r, j = max(free)
        assert math.isfinite(v)
        out[-r] = [-j]


def test_a_sweep_runs_a_plugin_beside_a_built_in(installed: Path, tmp_path: Path) -> None:
    """Real runs (2 seeds × 2 conditions, 3 robots): the coordinator and every agent are separate processes
    that import the plug-in themselves."""
    out = tmp_path / "sweep"
    assert cli.main(["sweep", PAPER, "--seeds", "2", "--robots", "3", "--conditions", "info,value-per-metre",
                     "--baseline", "info", "--no-record", "--quiet", "--set", "world.step_timeout=30",
                     "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert sorted((r["condition"], int(r["seed"])) for r in rows) == [
        ("info", 0), ("info", 1), ("value-per-metre", 0), ("value-per-metre", 1)]
    hashes = {}
    for cond, seed in (("info", 0), ("info", 1), ("value-per-metre", 0), ("value-per-metre", 1)):
        res = json.loads((out / "runs" / cond / f"s{seed}" / "result.json").read_text())
        assert res["completed"] and res["policy"] == cond and res["collisions"] == 0, (cond, seed)
        hashes[cond, seed] = res["trajectory_hash"]
    assert hashes["info", 0] != hashes["value-per-metre", 0] and hashes["info", 1] != hashes["value-per-metre", 1]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["baseline"] == "info" and set(summary["conditions"]) == {"info", "value-per-metre"}


def test_hysense_policies_lists_plugins_without_importing_them(installed: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["policies"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [x.split("\t")[0] for x in lines] == policies.names()
    assert any(x.startswith("value-per-metre\t(plug-in, not imported") for x in lines)
    assert not policies._LOADED  # listing imported no plug-in
    assert cli.main(["policies", "--check"]) == 2  # importing each: the broken ones are refused
    assert "entry point broken-import =" in capsys.readouterr().err

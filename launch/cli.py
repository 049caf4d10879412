"""The ``hysense`` command: run, node, bench (and sweep, report, inspect, render, fleet where installed).

This module is the parser, the dispatch and the small subcommands (node, bench, policies, the
recorder's); ``hysense run`` itself is launch/cli_run.py's, ``sweep`` and ``fleet`` their modules'.

Exit status: 0 for a completed mission whose invariants all hold, 1 with a one-line reason for a
mission that failed, 2 for bad input (nothing is started), 3 for a mission that completed but broke an
invariant of result.json (named on the summary line and on stderr).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from hysense.runtime import policies
from hysense.runtime.scenario import ScenarioError

# what each sweep condition (launch/conditions.py) is for: the README's table of conditions is made from
# these and CONDITIONS (condition_table), and a test checks that it is
CONDITION_NOTES = {  # a condition named after a policy is what the policy is (runtime/policies.py's summary)
    "info-known": "the paper's method, every target known from the start (Table I, row 1)",
    "info-unknown": "the paper's method, no target known: they are found by exploring (Table I, row 2)",
    "greedy-capped": "greedy-nearest that passes over a target once it has had K accurate readings (K chosen on "
                     "development seeds): the distance race without the sink of re-reading hopeless targets",
    "info-hungarian": "the paper's method, targets assigned by the Hungarian algorithm (marginal information "
                      "minus a distance cost) instead of each to its nearest robot",
    "info-unknown-frontier": "info-unknown, exploring by the team's coverage grid (frontiers) instead of (16)",
    "info-blind": "info-unknown-frontier with no obstacle known either",
    "info-blind-paper": "info-blind exploring by (16)",
}
ROLES = {"world": "hysense.world", "coordinator": "hysense.coordinator", "agent": "hysense.agents",
         "router": "hysense.runtime.router", "ros2": "hysense.bridge"}
BENCHES = {"bus": "hysense.bench.bench_bus", "world": "hysense.bench.bench_world",
           "planner": "hysense.bench.bench_planner",
           "scale": "hysense.bench.bench_scale", "floor": "hysense.bench.bench_floor",
           "recording": "hysense.bench.bench_recording",
           "faults": "hysense.bench.bench_faults", "soak": "hysense.bench.bench_soak",
           "engine": "hysense.bench.bench_engine"}


# the recorder's commands: `hysense NAME ARGS…` becomes `python -m MODULE ARGS…` (launch/ never imports recorder/)
RECORDER_COMMANDS = {  # name -> (module, the help line of `hysense --help`)
    "render": ("hysense.recorder",
               "render a run's capture files (DIR/rrd/*.hsrec) into DIR/run.rrd (--help for its options)"),
    "view": ("hysense.recorder.view", "serve a run's recording with Rerun's web viewer, bound to 127.0.0.1 "
                              "(prints the URL and the ssh line to reach it)"),
    "screenshots": ("hysense.recorder.screenshots", "the desktop viewer's screenshots of a run at some ticks "
                                            "(--help for its options)"),
    "report": ("hysense.recorder.report", "draw a run's paths and measurements (the paper's Fig. 7) as paths.png"),
    "inspect": ("hysense.recorder.inspect", "summarise a run's Rerun recording (processes, entities, ticks, events)"),
}


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one clear line, exit status 2
        sys.stderr.write(f"hysense: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    from hysense.launch.cli_run import add_run_parser  # (it imports this module's UsageError)

    ap = _Parser(prog="hysense", description="Coordinated robotic sensor planning: a fleet of processes over Zenoh.")
    ap.add_argument("--version", action="version", version=f"hysense {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    add_run_parser(sub)

    n = sub.add_parser("node", help="start one process of a run by hand (for fleets across machines)",
                       description="Starts one process of a run; `hysense node ROLE --help` lists its arguments "
                                   "(also in docs/INTERNALS.md).")
    n.add_argument("role", choices=sorted(ROLES))
    n.add_argument("args", nargs=argparse.REMAINDER, help="node arguments (--run, --scenario, --connect, …)")

    pol = sub.add_parser("policies", help="list the policies: built-in and plug-ins (entry points of group "
                                           f"{policies.GROUP})")
    pol.add_argument("--check", action="store_true", help="import every plug-in (a broken one: exit 2)")
    pol.set_defaults(func=_cmd_policies)

    b = sub.add_parser("bench", help="benchmarks (results go in BENCHMARKS.md)")
    b.add_argument("which", choices=sorted(BENCHES))
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("rest", nargs=argparse.REMAINDER)

    for name in ("render", "view", "screenshots"):
        _add_recorder_command(sub, name)
    for module in ("hysense.launch.sweep", "report", "inspect", "hysense.launch.fleet", "hysense.bridge.cli"):
        if module in RECORDER_COMMANDS:
            _add_recorder_command(sub, module)
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        mod.add_parser(sub)
    return ap


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hysense")
    except PackageNotFoundError:
        return "unknown (not installed)"


def condition_table() -> str:
    """The README's table: each sweep condition, the run options it sets, and what it is for."""
    from hysense.launch.conditions import CONDITIONS, condition_args

    lines = ["| condition | policy | targets known | obstacles known | assignment | explore | sets | what it is |",
             "|---|---|---|---|---|---|---|---|"]
    for name in CONDITIONS:
        args = condition_args(name)
        o = dict(zip(args[::2], args[1::2], strict=True))
        sets = ", ".join(f"`{v}`" for f, v in zip(args[::2], args[1::2], strict=True) if f == "--set") or "–"
        lines.append(f"| `{name}` | `{o['--policy']}` | {o['--known-targets']} | {o['--known-obstacles']} | "
                     f"{o['--assignment']} | {o['--explore']} | {sets} | "
                     f"{CONDITION_NOTES.get(name) or policies.get(o['--policy']).summary} |")
    return "\n".join(lines) + "\n"


def _add_recorder_command(sub: Any, name: str) -> None:
    module, what = RECORDER_COMMANDS[name]
    rp = sub.add_parser(name, help=what, description=what, add_help=False)
    rp.add_argument("args", nargs=argparse.REMAINDER)
    rp.set_defaults(func=lambda a, module=module: _exec_module(module, a.args))


def _mcap_to_inspect(args: list[str]) -> tuple[Path, bool] | None:
    """``hysense inspect RUN.mcap [--json]``: the export's path and --json (an MCAP file is read by the
    bridge's exporter, bridge/mcap_export.py, not by the recorder); None for any other arguments."""
    rest = [x for x in args if x != "--"]
    paths = [x for x in rest if not x.startswith("-")]
    if len(paths) == 1 and Path(paths[0]).suffix == ".mcap" and set(rest) - set(paths) <= {"--json"}:
        return Path(paths[0]), "--json" in rest
    return None


def _exec_module(module: str, args: list[str]) -> int:
    """Become ``python -m module args`` (the recorder's commands: launch/ never imports recorder/)."""
    os.execv(sys.executable, [sys.executable, "-m", module, *[x for x in args if x != "--"]])
    return 0  # not reached


def _cmd_node(a: argparse.Namespace) -> int:
    module = ROLES[a.role]
    argv = [sys.executable, "-m", module, *[x for x in a.args if x != "--"]]
    os.execv(sys.executable, argv)
    return 0  # not reached


def _cmd_bench(a: argparse.Namespace) -> int:
    try:
        mod = importlib.import_module(BENCHES[a.which])
    except ModuleNotFoundError as exc:
        raise UsageError(f"bench {a.which}: not available ({exc.name} is missing)") from None
    import inspect

    rest = [x for x in a.rest if x != "--"]
    if "--json" in rest:  # argparse's remainder swallows options after the bench's name
        a.json = True
        rest = [x for x in rest if x != "--json"]
    import contextlib

    takes_argv = "argv" in inspect.signature(mod.run).parameters
    if rest and not takes_argv:
        raise UsageError(f"bench {a.which} takes no further arguments (got {' '.join(rest)})")
    # whatever a benchmark prints itself goes to stderr: stdout carries exactly one JSON object
    with contextlib.redirect_stdout(sys.stderr):
        result = mod.run(json_out=False, argv=rest) if takes_argv else mod.run(json_out=False)
    print(json.dumps(result) if a.json else json.dumps(result, indent=1))
    return 0




def _cmd_policies(a: argparse.Namespace) -> int:
    """One line per policy: name, ordering, parameters and where it comes from (plug-ins imported with --check)."""
    for name in policies.names():
        if name in {p.name for p in policies.BUILTIN} or a.check:
            p = policies.get(name)
            params = ", ".join(f"{k}={v!r}" for k, v in p.params.items()) or "-"
            print(f"{name}\tordering {p.ordering}\tparams {params}\t{p.source}")
        else:
            print(f"{name}\t(plug-in, not imported: --check imports it)")
    return 0


def main(argv: list[str] | None = None) -> int:
    from hysense.launch.cli_run import cmd_run

    args = sys.argv[1:] if argv is None else argv
    mcap = _mcap_to_inspect(args[1:]) if args[:1] == ["inspect"] else None
    if mcap is not None:
        from hysense.bridge.cli import cmd_inspect_mcap

        return cmd_inspect_mcap(*mcap)
    if args and args[0] in RECORDER_COMMANDS:  # all their arguments are the recorder's (--help too)
        return _exec_module(RECORDER_COMMANDS[args[0]][0], args[1:])
    ap = build_parser()
    a = ap.parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(getattr(a, "log_level", "warning")).upper(), logging.WARNING),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        if a.command == "run":
            return cmd_run(a)
        if a.command == "node":
            return _cmd_node(a)
        if a.command == "bench":
            return _cmd_bench(a)
        return int(a.func(a))
    except (ScenarioError, UsageError, policies.PolicyError) as exc:
        print(f"hysense: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hysense: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())

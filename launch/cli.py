"""The ``hysense`` command: run, node, bench (and sweep, report, inspect, render, fleet where installed).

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

from hysense.runtime import policies, sched
from hysense.runtime.scenario import Scenario, ScenarioError, load_scenario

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


RUN_EXIT_STATUS = ("exit status: 0 the mission completed and every invariant of result.json holds; "
                   "1 the mission failed (the reason on stderr); 2 bad input, nothing started; "
                   "3 the mission completed but an invariant failed (lost or unreported measurements, "
                   "held ticks, a collision, an orphan, a fault not injected: named on the summary line)")


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one clear line, exit status 2
        sys.stderr.write(f"hysense: {message}\n")
        raise SystemExit(2)


def _add_run_args(p: argparse.ArgumentParser) -> None:
    from hysense.launch.conditions import CONDITIONS

    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("--condition", choices=list(CONDITIONS), metavar="NAME",
                   help="a sweep condition: sets --policy, --known-targets, --known-obstacles, --assignment and "
                        "--explore as hysense sweep does (the README's table); one of " + ", ".join(CONDITIONS))
    p.add_argument("--robots", type=int, help="number of robots (robots.count)")
    p.add_argument("--seed", type=int, help="seed: map (if generated), starts, true classes, noise")
    p.add_argument("--policy", metavar="NAME",
                   help="mission.policy (default: the scenario's): " + ", ".join(x.name for x in policies.BUILTIN)
                        + ", or a plug-in's (`hysense policies` lists those installed)")
    p.add_argument("--assignment", choices=("paper", "hungarian"), help="coordinator.assignment")
    p.add_argument("--known-targets", choices=("all", "none"), help="prior.targets")
    p.add_argument("--known-obstacles", choices=("all", "none"), help="prior.obstacles")
    p.add_argument("--explore", choices=("paper", "frontier"), help="planner.explore: (16) or the frontier value")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any scenario value, e.g. --set planner.l0=1.5 (repeatable)")
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    p.add_argument("--topology", choices=("client", "peer"), default="client",
                   help="zenoh topology: every process a client of the router (default), or peers meshing")
    p.add_argument("--zenoh-config", metavar="FILE", help="JSON5 zenoh configuration merged over the defaults")
    p.add_argument("--no-record", action="store_true", help="do not write Rerun recordings")
    p.add_argument("--sched", choices=sched.CHOICES, default="auto",
                   help="CPU scheduling policy of every process: auto (SCHED_BATCH in lockstep, as started "
                        "in realtime; runtime/sched.py), batch, or inherit")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="hysense", description="Coordinated robotic sensor planning: a fleet of processes over Zenoh.")
    ap.add_argument("--version", action="version", version=f"hysense {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run one mission and score it", epilog=RUN_EXIT_STATUS)
    _add_run_args(r)
    r.add_argument("-o", "--out", metavar="DIR", help="run directory (default runs/RUN_ID)")
    r.add_argument("--realtime", type=float, default=0.0, metavar="X",
                   help="run at X × wall clock instead of lockstep")
    r.add_argument("--timeout", type=float, metavar="SEC", help="wall-clock limit for the whole run")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): kill:ROLE[:ID]@T, stop:ROLE[:ID]@T+D, drop:KEY:P, "
                        "delay:KEY:MS, duplicate:KEY:P, garbage:KEY:RATE, kill:router@T")
    r.add_argument("--restart", action="append", default=[], metavar="ROLE=POLICY",
                   help="restart policy per role: never | on-failure[,delay=S][,cap=N]")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--run-id", help="run id (default: derived from scenario, seed and a random suffix)")
    r.add_argument("--viewer", action="store_true", help="spawn the Rerun viewer and stream to it live")
    r.add_argument("--connect-viewer", metavar="URL", help="stream to a running Rerun viewer (gRPC URL)")
    r.add_argument("--web-viewer", action="store_true",
                   help="serve the run live with Rerun's web viewer (prints the URL and the ssh line to reach it; "
                        "hysense view RUN serves it afterwards)")
    r.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="the address the web viewer listens on (default 127.0.0.1: this machine only)")
    r.add_argument("--listen", metavar="ENDPOINT",
                   help="where the run's router listens (default: a free port on 127.0.0.1), e.g. tcp/127.0.0.1:7447")
    r.add_argument("--connect", metavar="ENDPOINT",
                   help="join an existing Zenoh router (e.g. zenohd on another host) instead of starting one")
    r.add_argument("--secure", action="store_true",
                   help="mutual TLS with a certificate per process and the router's access-control policy "
                        "(docs/SECURITY.md)")
    r.add_argument("--ros2", action="store_true", help="also start the ROS 2 bridge (rmw_zenoh wire; docs/ROS2.md)")
    r.add_argument("--ros-domain", type=int, default=0, metavar="D", help="the bridge's ROS_DOMAIN_ID (default 0)")
    r.add_argument("--ros2-rate", type=float, default=20.0, metavar="HZ",
                   help="the bridge's /clock, /tf, odom and scan: at most HZ a second of wall time (default 20; "
                        "0: every tick): docs/ROS2.md")
    r.add_argument("--agent", metavar="ros2:I", help="robot I is driven from ROS 2 (/robotI/cmd_vel) through the "
                                                     "bridge instead of a hysense agent (implies --ros2)")
    r.add_argument("--engine", choices=("distributed", "local"), default="distributed",
                   help="distributed (default): every role its own process over Zenoh; local: the world, the "
                        "coordinator and every agent in this one process, in the same lockstep order and with "
                        "the same trajectory (no faults, --secure, --ros2, --realtime or live viewer)")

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


def scenario_from_args(a: argparse.Namespace) -> Scenario:
    overrides = list(a.set)
    _apply_condition(a)
    if a.robots is not None:
        if a.robots < 1:
            raise UsageError(f"--robots: expected a positive number, got {a.robots}")
        overrides.append(f"robots.count={a.robots}")
    if a.policy:
        try:
            policies.get(a.policy)  # refused here naming --policy (a plug-in is imported: a broken one is named)
        except policies.PolicyError as exc:
            raise UsageError(f"--policy {a.policy}: {exc}") from None
        overrides.append(f'mission.policy="{a.policy}"')
    if getattr(a, "assignment", None):
        overrides.append(f'coordinator.assignment="{a.assignment}"')
    if a.known_targets:
        overrides.append(f'prior.targets="{a.known_targets}"')
    if a.known_obstacles:
        overrides.append(f'prior.obstacles="{a.known_obstacles}"')
    if getattr(a, "explore", None):
        overrides.append(f'planner.explore="{a.explore}"')
    return load_scenario(a.scenario, seed=a.seed, overrides=overrides)


def _apply_condition(a: argparse.Namespace) -> None:
    """``--condition NAME``: fill in the run options the condition sets; an explicit option that
    contradicts it is bad input."""
    name = getattr(a, "condition", None)
    if not name:
        return
    from hysense.launch.conditions import condition_args

    args = condition_args(name)
    sets = [v for f, v in zip(args[::2], args[1::2], strict=True) if f == "--set"]
    a.set = [*sets, *(a.set or [])]  # the condition's overrides first: the user's --set wins
    for flag, value in zip(args[::2], args[1::2], strict=True):
        if flag == "--set":
            continue
        attr = flag[2:].replace("-", "_")
        given = getattr(a, attr, None)
        if given is not None and given != value:
            raise UsageError(f"--condition {name} sets {flag} {value}; {flag} {given} contradicts it")
        setattr(a, attr, value)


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


def _cmd_run(a: argparse.Namespace) -> int:
    from hysense.launch.inputs import check_out_dir, parse_endpoint
    from hysense.launch.run import DEFAULT_RESTART, RunOptions, new_run_id, run_mission
    from hysense.launch.supervisor import RestartPolicy

    scen = scenario_from_args(a)
    restart = {}
    for item in a.restart:
        role, eq, pol = item.partition("=")
        if not eq:
            raise UsageError(f"--restart {item}: expected ROLE=POLICY, e.g. agent=on-failure,cap=3")
        if role not in DEFAULT_RESTART:
            raise UsageError(f"--restart {item}: unknown role {role!r}; expected one of {', '.join(DEFAULT_RESTART)}")
        try:
            RestartPolicy.parse(pol)
        except ValueError as exc:
            raise UsageError(f"--restart {item}: {exc}") from None
        restart[role] = pol
    faults = list(scen.faults) + list(a.fault)
    if faults:
        try:
            from hysense.launch.faults import FaultPlan
        except ModuleNotFoundError:
            raise UsageError("--fault: fault injection is not available in this build") from None
        try:
            FaultPlan.from_specs(faults, scen)
        except ValueError as exc:
            raise UsageError(f"--fault: {exc}") from None
    if a.secure and a.topology == "peer":
        raise UsageError("--secure needs --topology client: peers mesh past the router, whose policy would not apply")
    if a.secure and a.listen and not a.listen.startswith("tls/"):
        raise UsageError(f"--listen {a.listen}: --secure listens with TLS only; expected tls/HOST:PORT")
    if a.secure and a.zenoh_config:
        raise UsageError("--secure makes each process's zenoh configuration; it cannot be combined with --zenoh-config")
    if a.secure and a.connect:
        raise UsageError("--secure starts its own router with the policy; join an existing secured network with "
                         "hysense node and the credentials of `python -m hysense.launch.secure` (docs/SECURITY.md)")
    if a.realtime < 0:
        raise UsageError(f"--realtime: expected X > 0 (or 0 for lockstep), got {a.realtime}")
    if a.timeout is not None and a.timeout <= 0:
        raise UsageError(f"--timeout: expected a positive number of seconds, got {a.timeout}")
    ros2_agent = _ros2_args(a, scen)
    from hysense.runtime.keys import check_run_id

    run_id = a.run_id or new_run_id(scen.name, scen.seed)
    try:
        check_run_id(run_id)
    except ValueError as exc:
        raise UsageError(f"--run-id: {exc}") from None
    out = Path(a.out) if a.out else Path("runs") / run_id
    try:
        check_out_dir(out)
    except ValueError as exc:
        raise UsageError(f"--out {out}: {exc}") from None
    for opt, ep in (("--listen", a.listen), ("--connect", a.connect)):
        try:
            if ep is not None:
                parse_endpoint(ep)
        except ValueError as exc:
            raise UsageError(f"{opt}: {exc}") from None
    if a.engine == "local":
        return _run_local(a, scen, faults, restart, run_id, out)
    viewer_url = a.connect_viewer
    viewer_proc = None
    if sum(map(bool, (a.viewer, a.web_viewer, a.connect_viewer))) > 1:
        raise UsageError("--viewer, --web-viewer and --connect-viewer: give one")
    if a.web_viewer:
        from hysense.launch.viewer import spawn_web_viewer

        try:
            viewer_proc, viewer_url = spawn_web_viewer(a.bind)
        except RuntimeError as exc:
            raise UsageError(f"--web-viewer: {exc}") from None
    if a.viewer:
        from hysense.launch.viewer import spawn_viewer

        try:
            viewer_proc, viewer_url = spawn_viewer()
        except RuntimeError as exc:
            raise UsageError(f"--viewer: {exc}") from None
    opts = RunOptions(scenario=scen, out=out, run_id=run_id, realtime=a.realtime, timeout=a.timeout,
                      log_level=a.log_level, mode=a.topology, zenoh_config=a.zenoh_config, faults=faults,
                      restart=restart, record=not a.no_record, progress=not a.quiet, viewer_url=viewer_url,
                      secure=a.secure, router_listen=a.listen, connect=a.connect, sched=a.sched,
                      ros2=a.ros2 or ros2_agent is not None, ros_domain=a.ros_domain, ros2_agent=ros2_agent,
                      ros2_rate=a.ros2_rate)
    sched.apply(opts.sched, opts.realtime <= 0)  # the launcher's own threads too (it follows every tick)
    try:
        code, result = run_mission(opts)
    finally:
        if viewer_proc is not None and viewer_proc.poll() is None and not a.web_viewer:
            print(f"the Rerun viewer (pid {viewer_proc.pid}) stays open; close it when done", file=sys.stderr)
    print_outcome(result, out, code)
    if a.web_viewer and viewer_proc is not None:
        from hysense.launch.viewer import keep_serving

        keep_serving(viewer_proc)
    return code


def _run_local(a: argparse.Namespace, scen: Any, faults: list[str], restart: dict[str, str], run_id: str,
               out: Path) -> int:
    """``hysense run --engine local``: refuse what needs processes (one line), else run in this process."""
    from hysense.engine.run import refused, run_local
    from hysense.launch.run import RunOptions

    opts = RunOptions(scenario=scen, out=out, run_id=run_id, realtime=a.realtime, timeout=a.timeout,
                      log_level=a.log_level, mode=a.topology, zenoh_config=a.zenoh_config, faults=faults,
                      restart=restart, record=not a.no_record, progress=not a.quiet,
                      viewer_url="live" if a.viewer or a.web_viewer or a.connect_viewer else None,
                      secure=a.secure, router_listen=a.listen, connect=a.connect, sched=a.sched,
                      ros2=a.ros2 or bool(a.agent), ros_domain=a.ros_domain)
    why = refused(opts)
    if why:
        raise UsageError(why)
    sched.apply(opts.sched, True)
    code, result = run_local(opts)
    print_outcome(result, out, code)
    return code


def print_outcome(result: dict, out: Path, code: int) -> None:
    """The summary line of a mission, where its files are, and the one-line reason of a failure."""
    from hysense.launch.result import summary_line

    summary = summary_line(result)
    print(summary)
    print(f"result:    {out / 'result.json'}")
    print(f"recording: {result['rrd'] or '(none)'}")
    print(f"logs:      {out / 'logs'}")
    if code == 1:
        print(f"hysense: mission failed: {result['reason']}", file=sys.stderr)
    elif code != 0:
        from hysense.launch.result import failed_invariants

        print(f"hysense: mission completed, but invariants failed: {', '.join(failed_invariants(result))}",
              file=sys.stderr)


def _ros2_args(a: argparse.Namespace, scen: Scenario) -> int | None:
    """Check --ros2, --ros-domain and --agent; the robot driven from ROS 2, if any."""
    if not 0 <= a.ros_domain <= 232:
        raise UsageError(f"--ros-domain {a.ros_domain}: expected 0..232")
    if not 0 <= a.ros2_rate <= 1000:
        raise UsageError(f"--ros2-rate {a.ros2_rate}: expected 0 (every tick) to 1000 Hz")
    if a.agent and a.secure:
        raise UsageError("--agent ros2:I cannot be combined with --secure (no role may turn ROS input into commands)")
    if not a.agent:
        return None
    from hysense.bridge.launch import parse_agent_spec

    try:
        return parse_agent_spec(a.agent, scen.robots.count)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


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
            return _cmd_run(a)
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

"""``hysense run``: its options, the scenario they resolve to (``--condition``, ``--robots``,
``--policy``, ``--set`` … over the scenario file), the checks of everything else it is given (one
line, exit 2, before anything starts), and the run itself: distributed (launch/run.py) or, with
``--engine local``, in this process (engine/run.py). ``print_outcome`` prints a mission's summary.

The ``hysense`` command's parser, its other subcommands and its exit statuses are launch/cli.py's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hysense.launch.cli import UsageError
from hysense.runtime import policies, sched
from hysense.runtime.scenario import Scenario, load_scenario

RUN_EXIT_STATUS = ("exit status: 0 the mission completed and every invariant of result.json holds; "
                   "1 the mission failed (the reason on stderr); 2 bad input, nothing started; "
                   "3 the mission completed but an invariant failed (lost or unreported measurements, "
                   "held ticks, a collision, an orphan, a fault not injected: named on the summary line)")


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


def add_run_parser(sub: Any) -> None:
    """``hysense run``: the scenario's options (shared with the sweep's conditions) and the run's own."""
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


def cmd_run(a: argparse.Namespace) -> int:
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

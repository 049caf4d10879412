"""``hysense run --engine local``: one mission in this process (engine/local.py), with the same run
directory as a distributed run: ``scenario.json``, the agents' logs in ``state/``, the capture files in
``rrd/`` rendered into ``run.rrd``, and ``result.json`` built by the same code (``engine: "local"``,
no processes)."""

from __future__ import annotations

import logging
import shutil
import signal
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

from hysense.engine.local import LocalEngine
from hysense.engine.record import Recorders, render
from hysense.launch.result import build_result, exit_status, write_result
from hysense.launch.run import RunOptions

log = logging.getLogger("hysense.engine")

ENGINES = ("distributed", "local")


def refused(opts: RunOptions, extra: dict[str, bool] | None = None) -> str | None:
    """Why ``opts`` cannot run under the local engine (one line), or None. ``extra``: further options
    of the caller's, by flag, that are set."""
    why = {"--fault (or the scenario's faults)": bool(opts.faults), "--restart": bool(opts.restart),
           "--secure": opts.secure, "--ros2 and --agent ros2:I": opts.ros2 or opts.ros2_agent is not None,
           "--realtime": opts.realtime > 0, "--connect": opts.connect is not None,
           "--listen": opts.router_listen is not None, "--topology peer": opts.mode == "peer",
           "--zenoh-config": opts.zenoh_config is not None,
           "a live viewer (--viewer, --web-viewer, --connect-viewer)": opts.viewer_url is not None,
           **(extra or {})}
    given = [name for name, on in why.items() if on]
    if not given:
        return None
    return (f"--engine local runs one process in lockstep with no bus: {', '.join(given)} "
            f"{'needs' if len(given) == 1 else 'need'} --engine distributed")


class _Launcher:
    """What ``launch.result.build_result`` reads of a launcher, for a run with no processes."""

    engine = "local"

    def __init__(self, opts: RunOptions):
        self.o = opts
        self.s = opts.scenario
        self.out = opts.out
        self.t_wall0 = time.monotonic()
        self.first_tick_wall: float | None = None
        self.done_wall: float | None = None
        self.done: Any = None
        self.fail_reason: str | None = None
        self.stop_reason: str | None = None
        self.tick_k = -1
        self.sim_t = 0.0
        self.events: list[dict] = []
        self.recorder_summary: dict[str, Any] | None = None
        self.fault_plan = None
        self.sup = types.SimpleNamespace(children=[])


def launcher_for(opts: RunOptions, eng: LocalEngine, t_wall0: float) -> _Launcher:
    """The launcher's view of ``eng`` as it stands (for ``build_result``)."""
    m = _Launcher(opts)
    m.t_wall0 = m.first_tick_wall = t_wall0
    m.done = eng.done
    m.tick_k, m.sim_t = eng.planned, eng.world.t
    if eng.done is None and eng.over:
        m.fail_reason = (f"the time limit of {opts.scenario.world.time_limit:.0f} s passed (the world stopped "
                         f"ticking at {eng.world.t:.1f} s and no Done came)")
    elif eng.done is None:
        m.stop_reason = f"not over: at tick {eng.k}"
    return m


def prepare_dir(out: Path, scenario: Any) -> None:
    """The run directory as a distributed run starts it: nothing of a previous run left in it."""
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("rrd", "state", "secure"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    for name in ("result.json", "run.rrd", "blueprint.rbl"):
        (out / name).unlink(missing_ok=True)
    (out / "rrd").mkdir()
    (out / "state").mkdir()
    scenario.write_json(out / "scenario.json")


def collect(eng: LocalEngine) -> dict[str, Any]:
    """What a distributed launcher asks for at the end: the truth, every agent's log, the
    coordinator's state and its last coverage grid."""
    from hysense.launch.score import coverage_share

    cov = eng.coverage_msg
    return {"truth": eng.truth(), "coord": eng.coord_state(),
            "logs": {core.robot: core.snapshot() for core in eng.agents},
            "coverage": coverage_share(cov, eng.scenario),
            "coverage_grid": {"k": cov.k, "cell": cov.cell, "nx": cov.nx, "ny": cov.ny,
                              "rows": [list(x) for x in cov.rows]}}


def run_local(opts: RunOptions) -> tuple[int, dict[str, Any]]:
    """Run one mission in this process to its end; (exit status, result) as ``launch.run.run_mission``."""
    m = _Launcher(opts)
    prepare_dir(opts.out, opts.scenario)
    stop = threading.Event()
    prev: dict[signal.Signals, Any] = {}

    def on_signal(signum: int, frame: Any) -> None:
        m.stop_reason = f"interrupted by {signal.Signals(signum).name}"
        stop.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            prev[sig] = signal.signal(sig, on_signal)
    viz = Recorders(opts.run_id, opts.out) if opts.record else None
    got: dict[str, Any] = {"truth": None, "coord": None, "logs": {}}
    eng: LocalEngine | None = None
    try:
        eng = LocalEngine(opts.scenario, opts.out, viz)
        m.first_tick_wall = time.monotonic()
        deadline = m.t_wall0 + opts.timeout if opts.timeout is not None else None
        last_line = 0.0
        while not eng.over and not stop.is_set():
            eng.tick()
            m.tick_k, m.sim_t = eng.planned, eng.world.t
            now = time.monotonic()
            if deadline is not None and now > deadline:
                m.fail_reason = f"wall-clock timeout after {opts.timeout:.0f} s (sim time {m.sim_t:.1f} s)"
                break
            if opts.progress and now - last_line >= (0.5 if sys.stderr.isatty() else 10.0):
                last_line = now
                _progress(m, eng)
        m.done = eng.done
        if eng.done is not None:
            m.done_wall = time.monotonic()
        elif m.fail_reason is None and m.stop_reason is None:
            m.fail_reason = (f"the time limit of {opts.scenario.world.time_limit:.0f} s passed (the world stopped "
                             f"ticking at {eng.world.t:.1f} s and no Done came)")
        if m.stop_reason is None:
            got = collect(eng)
    except Exception as exc:
        m.fail_reason = m.fail_reason or f"engine error: {type(exc).__name__}: {exc}"
        log.exception("engine error")
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)
        if eng is not None:
            eng.close()
    rrd = None
    if viz is not None:
        if eng is not None:
            _record_score(viz, m, got, opts)
            viz.finish(eng)
        m.recorder_summary = render(opts.out, opts.run_id)
        rrd = opts.out / "run.rrd"
        if not rrd.exists():
            rrd = None
            log.warning("no recording: the recorder wrote no run.rrd (see %s)", opts.out / "logs" / "recorder.log")
    result = build_result(m, got, time.monotonic() - m.t_wall0, rrd)
    write_result(opts.out / "result.json", result)
    if opts.progress:
        from hysense.launch.progress import final_line

        _write_line(final_line(m.s, result), final=True)
    return exit_status(result), result


def _record_score(viz: Recorders, m: _Launcher, got: dict[str, Any], opts: RunOptions) -> None:
    """The score curve into the launcher's stream, as a distributed launcher writes it."""
    from hysense.launch.result import score_record
    from hysense.runtime.recording import open_recording

    rec = open_recording(opts.run_id, "launch", "0", 1, opts.out)
    viz.streams.append(rec)
    curve = score_record(m, got)
    if curve is not None:
        rec.write(curve)


def _progress(m: _Launcher, eng: LocalEngine) -> None:
    from hysense.launch.progress import running_line

    _write_line(running_line(m.s, eng.coordinator.status(max(eng.planned, 0)), eng.world.t,
                             time.monotonic() - m.t_wall0), final=False)


def _write_line(line: str, final: bool) -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line + ("\n" if final else ""))
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()

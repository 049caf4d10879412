"""The launcher's side of one distributed run: :class:`Mission` starts the router, the world, the
coordinator and the agents as supervised OS processes, follows the mission to ``Done`` (progress,
faults, restarts), collects the truth and the coordinator's state, scores, and shuts everything down
with the recorder finishing ``run.rrd``.

Its hooks (``_here``, ``_credentials``, ``_router_listen``, ``_router_extra``, ``_router_config``,
``_open_bus``) let one host of a fleet run only its share (launch/fleet.py). The options it takes and
``run_mission``, which drives it from start to result, are launch/run.py's.
"""

from __future__ import annotations

import functools
import json
import logging
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hysense.launch.inputs import parse_endpoint
from hysense.launch.run import DEFAULT_RESTART, free_port, wait_port
from hysense.launch.supervisor import RestartPolicy, Supervisor, child_setup, python_module_argv
from hysense.runtime import keys

if TYPE_CHECKING:
    from hysense.launch.run import RunOptions

log = logging.getLogger("hysense.run")


class Mission:
    """The launcher's side of one run."""

    def __init__(self, opts: RunOptions):
        self.o = opts
        self.s = opts.scenario
        self.out = opts.out
        self.t_wall0 = time.monotonic()
        self.sim_t = 0.0
        self.tick_k = -1
        self.done: Any = None
        self.status: Any = None
        self.stop_reason: str | None = None
        self.fail_reason: str | None = None
        self._lock = threading.Lock()
        self.bus: Any = None
        self.sup = Supervisor(self.out / "logs")
        self.router_ep = ""
        self.fault_plan: Any = None
        self.events: list[dict] = []
        self.rec: Any = None
        self.recorder: subprocess.Popen | None = None
        self.recorder_summary: dict[str, Any] | None = None
        self.first_tick_wall: float | None = None
        self.done_wall: float | None = None

    def log_event(self, text: str) -> None:
        """An event of the launcher's (faults, exits, restarts): result.json and the Rerun ``events`` log."""
        ev = {"what": "event", "text": text, "sim_time": round(self.sim_t, 3),
              "wall": round(time.monotonic() - self.t_wall0, 4)}
        self.events.append(ev)
        log.info("%s", text)
        if self.rec:
            from hysense.runtime.records import Event

            self.rec.write(Event.of(max(self.tick_k, 0), self.sim_t, f"[launch] {text}", "WARN"))

    # ------------------------------------------------------------------ set-up
    def _restart_policy(self, role: str) -> RestartPolicy:
        return RestartPolicy.parse(self.o.restart.get(role, DEFAULT_RESTART[role]))

    def _common(self, role: str, node_id: str, incarnation: int) -> list[str]:
        a = ["--run", self.o.run_id, "--scenario", str(self.out / "scenario.json"),
             "--connect", self.router_ep, "--out", str(self.out), "--incarnation", str(incarnation),
             "--log-level", self.o.log_level, "--launcher-token", "--mode", self.o.mode,
             "--sched", self.o.sched_policy]
        if self.o.mode == "peer":
            a += ["--listen", f"tcp/{self.o.listen_host}:{free_port(self.o.listen_host)}"]
        if self.o.realtime > 0:
            a += ["--realtime", str(self.o.realtime)]
        if self.o.zenoh_config:
            a += ["--zenoh-config", self.o.zenoh_config]
        if not self.o.record:
            a += ["--no-record"]
        for f in self.o.faults:
            a += ["--fault", f]
        if self.secure_dir is not None:
            a += ["--zenoh-config", str(self.secure_dir / f"{role}-{node_id}.json5")]
        return a

    secure_dir: Path | None = None

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for sub in ("rrd", "state", "secure"):  # a reused run directory: nothing of the last run may leak in
            if (self.out / sub).exists():
                shutil.rmtree(self.out / sub)
        for name in ("result.json", "run.rrd", "blueprint.rbl"):
            (self.out / name).unlink(missing_ok=True)
        (self.out / "rrd").mkdir(exist_ok=True)
        (self.out / "state").mkdir(exist_ok=True)
        self.s.write_json(self.out / "scenario.json")
        host = self.o.listen_host
        port = free_port(host)
        self.router_ep = f"{'tls' if self.o.secure else 'tcp'}/{host}:{port}"  # --secure: mutual TLS
        if self.o.connect:
            self.router_ep = self.o.connect
            self._open_bus()
            self._start_nodes()
            return
        if self.o.router_listen:
            self.router_ep = self.o.router_listen
            _, host, port = parse_endpoint(self.router_ep)
        self.secure_dir = self._credentials()
        router_args = [*(x for ep in self._router_listen() for x in ("--listen", ep)), "--sched",
                       self.o.sched_policy, *self._router_extra()]
        if self.secure_dir is not None:
            router_args += ["--zenoh-config", str(self._router_config())]
        router = self.sup.add("router", "0", lambda inc: python_module_argv("hysense.runtime.router", *router_args),
                              self._restart_policy("router"))
        self.sup.start(router)
        if not wait_port(host, port, 20.0, router):
            raise RuntimeError(f"the router did not start on {self.router_ep} (see {router.log_path})")
        self._open_bus()
        self._start_nodes()

    # hooks for a host that runs only its share of a fleet (launch/fleet.py)
    def _here(self, role: str, node_id: str) -> bool:
        """True if this launcher starts (role, id): here, every process of the run."""
        return True

    def _credentials(self) -> Path | None:
        """The directory of every process's credentials (``--secure``), written for this run."""
        if not self.o.secure:
            return None
        from hysense.launch.secure import make_credentials

        host = self.router_ep.split("/", 1)[1].rpartition(":")[0].strip("[]")  # the router's certificate names it
        return make_credentials(self.out / "secure", self.o.run_id, self.s.robots.count,
                                [host, self.o.listen_host, "127.0.0.1", "localhost"],
                                ros_domain=self.o.ros_domain if self.o.ros2 else None)

    def _router_listen(self) -> list[str]:
        return [self.router_ep]

    def _router_extra(self) -> list[str]:
        return []

    def _router_config(self) -> Path:
        assert self.secure_dir is not None
        return self.secure_dir / "router-0.json5"

    def _argv(self, role: str, node_id: str, module: str, pre: list[str], incarnation: int) -> list[str]:
        """The command line of ``role``/``node_id``'s incarnation ``incarnation``."""
        return python_module_argv(module, *pre, *self._common(role, node_id, incarnation))

    def _start_nodes(self) -> None:
        nodes = [("world", "0", "hysense.world", []), ("coordinator", "0", "hysense.coordinator", []),
                 *[("agent", str(i), "hysense.agents", ["--id", str(i)]) for i in range(self.s.robots.count)
                   if i != self.o.ros2_agent]]  # a robot driven from ROS 2 has the bridge as its agent
        children = [self.sup.add(role, nid, functools.partial(self._argv, role, nid, mod, pre),
                                 self._restart_policy(role))
                    for role, nid, mod, pre in nodes if self._here(role, nid)]
        for ch in children:
            self.sup.start(ch)
        if self.o.ros2 or self.o.ros2_agent is not None:
            from hysense.bridge.launch import start_bridge

            start_bridge(self)
        self.sup.on_event = self._on_sup_event
        self._open_recording()

    def _open_recording(self) -> None:
        """The launcher's own capture stream (faults and exits on ``events``) and the recorder process
        (``python -m hysense.recorder``) that renders every capture file of the run into ``DIR/run.rrd`` (and a
        live viewer) as the run goes. Started once the fleet is starting, at the idle priority unless a
        viewer watches: it imports rerun, about half a second of CPU that should not delay the router
        and the nodes."""
        from hysense.runtime.recording import open_recording

        self.rec = open_recording(self.o.run_id, "launch", "0", 1, self.out, enabled=self.o.record)
        if not self.o.record:
            return
        argv = python_module_argv("hysense.recorder", str(self.out), "--run-id", self.o.run_id, "--follow")
        if not self.o.viewer_url:
            argv += ["--idle"]
        if self.o.viewer_url:
            argv += ["--viewer", self.o.viewer_url]
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        with open(logs / "recorder.log", "ab") as err:
            self.recorder = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                                             env=self.sup.env, preexec_fn=child_setup, close_fds=True)

    def finish_recorder(self, timeout: float = 300.0) -> None:
        """Let the recorder read what the processes left, write ``run.rrd`` and exit (its summary in
        ``self.recorder_summary``). Called once the fleet is down; safe twice."""
        proc, self.recorder = self.recorder, None
        if proc is None:
            return
        t0 = time.monotonic()
        try:
            out, _ = proc.communicate(timeout=timeout)  # closes its stdin: the run is over
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        summary: dict[str, Any] = {"pid": proc.pid, "exit_code": proc.returncode,
                                   "finish_wall": round(time.monotonic() - t0, 3)}
        try:
            summary.update(json.loads(out.decode().strip().splitlines()[-1]))
        except (ValueError, IndexError):
            log.warning("the recorder exited with %s and no summary (see logs/recorder.log)", proc.returncode)
        refused = summary.get("refused") or {}
        if refused or summary.get("errors"):
            log.warning("the recorder refused %d record(s) and could not read %d file(s) (result.json's "
                        "recorder, logs/recorder.log): %s", sum(refused.values()), len(summary.get("errors") or {}),
                        "; ".join(list(refused)[:3]))
        self.recorder_summary = summary

    def _open_bus(self) -> None:
        from hysense.runtime.bus import Bus, BusConfig
        from hysense.runtime.messages import Done, Status, Tick

        cfg_file = str(self.secure_dir / "launch-0.json5") if self.secure_dir is not None else self.o.zenoh_config
        self.bus = Bus(BusConfig(self.o.run_id, connect=[self.router_ep], listen=[], mode="client",
                                 zenoh_config=cfg_file), role="launch", node_id="0",
                       incarnation=int(time.time() * 1000) % (1 << 40))
        self.bus.declare_alive()
        self.bus.subscribe(keys.done(self.o.run_id), Done, self._on_done)
        self.bus.subscribe(keys.status(self.o.run_id), Status, self._on_status)
        self.bus.subscribe(keys.tick(self.o.run_id), Tick, self._on_tick)

    def _on_done(self, key: str, msg: Any) -> None:
        with self._lock:
            if self.done is None:
                self.done = msg
                self.done_wall = time.monotonic()

    def _on_status(self, key: str, msg: Any) -> None:
        self.status = msg

    def _on_tick(self, key: str, msg: Any) -> None:
        if self.first_tick_wall is None:
            self.first_tick_wall = time.monotonic()
        if msg.k > self.tick_k:
            self.tick_k = msg.k
            self.sim_t = msg.t

    def _on_sup_event(self, ev: dict) -> None:
        if ev["what"] == "exit":
            if not ev.get("expected"):
                self.log_event(f"{ev['process']} (pid {ev['pid']}, incarnation {ev['incarnation']}) exited with "
                               f"code {ev['exit_code']}")
        elif ev["what"] == "restart":
            self.log_event(f"{ev['process']} restarted: pid {ev['pid']}, incarnation {ev['incarnation']}")

    # ------------------------------------------------------------------ the loop
    def wait(self) -> None:
        s = self.s
        limit = self.o.timeout
        if limit is None:
            pace = self.o.realtime if self.o.realtime > 0 else 5.0
            limit = max(300.0, 3.0 * s.world.time_limit / pace + s.world.startup_timeout)
        last_line = 0.0
        tty = sys.stderr.isatty()
        while True:
            exited = self.sup.poll()
            agents = [c for c in self.sup.children if c.role == "agent"]
            if agents and all(c.gone for c in agents):
                self.fail_reason = "every agent process exited (" + ", ".join(
                    f"{c.name}: code {c.exit_code}" for c in agents) + ")"
            for c in exited:
                if c.gone and c.role in ("world", "router") and not c.expected_exit:
                    self.fail_reason = f"the {c.name} process exited with code {c.exit_code}"
                if c.gone and c.role == "coordinator" and not c.expected_exit:
                    self.fail_reason = f"the coordinator exited with code {c.exit_code} and is not restarted"
            if self.fault_plan is not None:
                self.fault_plan.step(self)
            if self.done is not None:
                break
            if self.fail_reason or self.stop_reason:
                break
            if self._ticking_ended(s.world.time_limit):
                # the world stops at the time limit; a coordinator that was down then never says Done
                self.fail_reason = (f"the time limit of {s.world.time_limit:.0f} s passed (the world stopped "
                                    f"ticking at {self.sim_t:.1f} s and no Done came)")
                break
            if time.monotonic() - self.t_wall0 > limit:
                self.fail_reason = f"wall-clock timeout after {limit:.0f} s (sim time {self.sim_t:.1f} s)"
                break
            if self.o.progress:
                now = time.monotonic()
                if now - last_line >= (0.5 if tty else 10.0):
                    last_line = now
                    self._progress(tty)
            time.sleep(0.05)

    def _ticking_ended(self, time_limit: float, quiet: float = 10.0) -> bool:
        """True once sim time is past the limit and no tick came for ``quiet`` wall seconds."""
        now = time.monotonic()
        if self.tick_k != self._last_k_seen:
            self._last_k_seen, self._last_tick_wall = self.tick_k, now
        return self.sim_t >= time_limit and now - self._last_tick_wall > quiet

    _last_k_seen = -1
    _last_tick_wall = 0.0

    def _progress(self, tty: bool, final: bool = False) -> None:
        from hysense.launch.progress import running_line

        self._write_progress(running_line(self.s, self.status, self.sim_t, time.monotonic() - self.t_wall0),
                             tty, final)

    def final_progress(self, result: dict[str, Any]) -> None:
        """The progress line's last refresh, from the scored result (launch/progress.py)."""
        from hysense.launch.progress import final_line

        self._write_progress(final_line(self.s, result), sys.stderr.isatty(), True)

    def _write_progress(self, line: str, tty: bool, final: bool) -> None:
        if tty:
            sys.stderr.write("\r" + line + ("\n" if final else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    # ------------------------------------------------------------------ the end
    def collect(self) -> dict[str, Any]:
        """Ask the world for the truth, the coordinator for its state and every agent for its log."""
        from hysense.runtime.messages import AgentLog, CoordState, Truth

        run = self.o.run_id
        got: dict[str, Any] = {"truth": None, "coord": None, "logs": {}}
        for _ in range(3):
            r = self.bus.query(keys.truth(run), Truth, timeout=5.0)
            if r:
                got["truth"] = r[0]
                break
        # the agents' logs first, then the coordinator's state: whatever an agent held when asked was
        # reported before, so a coordinator that lost nothing has fused it by the time it answers
        for i in range(self.s.robots.count):
            r = self.bus.query(keys.log(run, i), AgentLog, timeout=5.0)
            if r:
                got["logs"][i] = r[0]
        for _ in range(3):
            r = self.bus.query(keys.coord_state(run), CoordState, timeout=10.0)
            if r:
                got["coord"] = r[0]
                break
        from hysense.launch.score import coverage_share  # coverage: the share seen at the end
        from hysense.runtime.messages import Coverage
        r = self.bus.query(keys.coverage(run), Coverage, timeout=5.0)
        got["coverage"] = coverage_share(r[0], self.s) if r else None
        got["coverage_grid"] = {"k": r[0].k, "cell": r[0].cell, "nx": r[0].nx, "ny": r[0].ny,
                                "rows": [list(x) for x in r[0].rows]} if r else None
        return got

    def record_score(self, got: dict[str, Any]) -> None:
        """The score curve (joined with the truth) into the launcher's capture stream, for the recording."""
        if self.rec:
            from hysense.launch.result import score_record

            rec = score_record(self, got)
            if rec is not None:
                self.rec.write(rec)

    def shutdown(self) -> None:
        from hysense.runtime.messages import Control

        if self.fault_plan is not None:
            self.fault_plan.release(self)
        if self.bus is not None:
            try:
                self.bus.put(keys.control(self.o.run_id), Control(cmd="shutdown", reason="mission over"))
            except Exception as exc:  # the bus may be gone; supervision escalates anyway
                log.warning("could not publish shutdown: %s", exc)
        self.sup.shutdown(grace=8.0, order=["router"])
        if self.rec:
            from hysense.runtime.recording import close_recording

            close_recording(self.rec)
        self.finish_recorder()
        if self.bus is not None:
            try:
                self.bus.close()
            except Exception:
                pass
            self.bus = None

"""The recording of a local run: one capture stream per role, as each process of a distributed run
writes its own (``DIR/rrd/{role}-{id}-{incarnation}.hsrec``), fed by the same viz classes at the
same points of the tick; ``python -m hysense.recorder DIR`` renders them into ``DIR/run.rrd`` afterwards."""

from __future__ import annotations

import json
import logging
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hysense.agents.core import AgentCore
from hysense.agents.viz import AgentViz
from hysense.coordinator.viz import CoordViz
from hysense.runtime.recording import close_recording, open_recording
from hysense.world.viz import WorldViz

if TYPE_CHECKING:
    from hysense.engine.local import LocalEngine

log = logging.getLogger("hysense.engine")


class Recorders:
    """The world's, the coordinator's and every agent's capture stream of run ``run_id`` in ``out``."""

    def __init__(self, run_id: str, out: Path):
        self.run_id, self.out = run_id, out
        self.streams: list[Any] = []
        self.world: WorldViz | None = None
        self.coord: CoordViz | None = None
        self.agents: dict[int, AgentViz] = {}
        self._joined: list[str] = []

    def _open(self, role: str, node_id: int | str) -> Any:
        from hysense.engine.local import INCARNATION

        rec = open_recording(self.run_id, role, node_id, INCARNATION, self.out)
        self.streams.append(rec)
        return rec

    def start(self, eng: LocalEngine) -> None:
        sc = eng.scenario
        self.world = WorldViz(self._open("world", 0), sc)
        self.world.static()
        self.world.truth_static(eng.world.model.conditions)
        self.coord = CoordViz(self._open("coordinator", 0), eng.coordinator)
        self.agents = {core.robot: AgentViz(self._open("agent", core.robot), core.robot) for core in eng.agents}
        # the world logs each agent's liveliness token with its first frame
        self._joined = [f"agent {core.robot} incarnation {core.incarnation} joined" for core in eng.agents]

    def world_tick(self, eng: LocalEngine, k: int) -> None:
        assert self.world is not None
        self.world.sensed(k, eng.world, range(eng.world.n), [("INFO", text) for text in self._joined])
        self._joined = []

    def agent_tick(self, core: AgentCore) -> None:
        core.record(self.agents[core.robot])

    def coordinator_tick(self, eng: LocalEngine, k: int, plan: Any, events: list, cov_msg: Any,
                         contacts: list) -> None:
        assert self.world is not None and self.coord is not None
        for r, pair, other, (x, y) in contacts:
            what = f"robot {r} hit {pair.split('-', 1)[1]}" + (f" {other}" if other is not None else "")
            self.world.event(k, eng.world.t, f"tick {k}: collision: {what} at ({x:.2f}, {y:.2f})", "WARN")
        if cov_msg is not None:
            self.coord.coverage(cov_msg)
        self.coord.log_tick(k, plan, events)

    def finish(self, eng: LocalEngine) -> None:
        """The end of the run: the truth into the world's stream; every stream flushed and closed."""
        if self.world is not None:
            self.world.flush()
            self.world.truth(eng.truth())
            self.world.flush()
        if self.coord is not None:
            self.coord.flush()
        for v in self.agents.values():
            v.flush()
        for rec in self.streams:
            close_recording(rec)
        self.streams = []


def render(out: Path, run_id: str, timeout: float = 300.0) -> dict[str, Any]:
    """Render ``out/rrd``'s capture files into ``out/run.rrd`` (``python -m hysense.recorder``); its summary."""
    from hysense.launch.supervisor import python_module_argv

    argv = python_module_argv("hysense.recorder", str(out), "--run-id", run_id)
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    with open(logs / "recorder.log", "ab") as err:
        try:
            proc = subprocess.run(argv, stdout=subprocess.PIPE, stderr=err, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            return {"exit_code": None, "error": f"no recording within {timeout:.0f} s"}
    summary: dict[str, Any] = {"exit_code": proc.returncode}
    try:
        summary.update(json.loads(proc.stdout.decode().strip().splitlines()[-1]))
    except (ValueError, IndexError):
        log.warning("the recorder exited with %s and no summary (see logs/recorder.log)", proc.returncode)
    return summary

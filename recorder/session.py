"""The recorder's stream: capture files in, one Rerun recording out.

A :class:`Renderer` opens one ``rr.RecordingStream("hysense", recording_id=RUN)`` (to a file and/or
a live viewer), sends the default blueprint (recorder/blueprint.py) as the active and default one,
and on each :meth:`Renderer.pump` reads what every capture file gained (runtime.recording.
RecordReader) and draws it (recorder/render.py), the records of each type together. Errors are
visible, never silent: a record that does not decode is refused by the reader, one that cannot be
drawn by the renderer; each is counted by file, record type and reason, the first of each kind is
logged, and the summary lists them all (``refused``). A file that cannot be read is reported in
``errors`` and the others still render.
"""

from __future__ import annotations

import logging
import os
import subprocess
import threading
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import rerun as rr

from hysense.recorder.render import RENDER, Scene, orient
from hysense.runtime.messages import Message
from hysense.runtime.recording import APP_ID, SUFFIX, RecordReader

if TYPE_CHECKING:
    from hysense.runtime.scenario import Scenario

log = logging.getLogger("hysense.recorder")


class Renderer:
    """One rerun stream fed from capture files."""

    def __init__(self, run_id: str, rrd: Path | None, viewer_url: str | None = None, blueprint: Any = None,
                 scene: Scene | None = None, until: int | None = None):
        rr.set_strict_mode(True)  # what rerun refuses raises, and the record is counted as refused
        self.run_id = run_id
        self.rrd = rrd
        self.rec = rr.RecordingStream(APP_ID, recording_id=run_id)
        sinks: list[Any] = []
        if rrd is not None:
            rrd.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(rrd)))
        if viewer_url:
            sinks.append(rr.GrpcSink(viewer_url))
        self.rec.set_sinks(*sinks)
        if blueprint is not None:
            try:
                self.rec.send_blueprint(blueprint, make_active=True, make_default=True)
            except Exception as exc:  # a run never fails for its layout
                log.warning("blueprint not sent: %s", exc)
        orient(self.rec)
        self.scene = scene or Scene()
        self.readers: dict[Path, RecordReader] = {}
        self.until = until  # draw only what happened up to this tick (a recording cut at tick k)
        self.records = 0
        self.refused: Counter[str] = Counter()

    def add(self, path: Path) -> None:
        if path not in self.readers:
            self.readers[path] = RecordReader(path)

    def scan(self, folder: Path) -> None:
        for p in sorted(folder.glob(f"*{SUFFIX}")):
            self.add(p)

    def pump(self, final: bool = False) -> int:
        """Draw what every file gained since the last call; the number of records read."""
        n = 0
        for path, r in self.readers.items():
            had_header = r.header is not None
            recs = r.read(final=final)
            if not had_header and r.header is not None:
                self.draw([r.header], path.name)
            self.draw(recs, path.name)
            n += len(recs)
        self.records += n
        return n

    def draw(self, recs: list[Message], source: str = "") -> None:
        """Records of one file, in order: each run of one type drawn together; a run that fails is
        drawn record by record, so that only a bad record is refused."""
        if self.until is not None:
            recs = [r for r in recs if getattr(r, "k", -1) <= self.until]
        i = 0
        while i < len(recs):
            j = i + 1
            while j < len(recs) and type(recs[j]) is type(recs[i]):
                j += 1
            self._draw(recs[i:j], source)
            i = j

    def _draw(self, recs: list[Message], source: str) -> None:
        fn = RENDER.get(type(recs[0]))
        if fn is None:
            self._refuse(source, type(recs[0]).__name__, "no renderer", len(recs))
            return
        try:
            fn(self.rec, self.scene, recs)
        except Exception as exc:
            if len(recs) == 1:
                self._refuse(source, type(recs[0]).__name__, f"{type(exc).__name__}: {exc}")
            else:  # (the renderers check a batch before they draw any of it)
                for rec in recs:
                    self._draw([rec], source)

    def _refuse(self, source: str, kind: str, reason: str, n: int = 1) -> None:
        key = f"{source}: {kind}: {reason[:160]}"
        if key not in self.refused:
            log.warning("record refused: %s", key)
        self.refused[key] += n

    def close(self) -> dict[str, Any]:
        try:
            self.rec.flush(timeout_sec=30.0)
        except Exception as exc:
            log.warning("recording flush failed: %s", exc)
        try:
            self.rec.disconnect()
        except Exception as exc:
            log.warning("recording close failed: %s", exc)
        refused = dict(self.refused)
        for p, r in self.readers.items():
            for key, n in r.bad.items():
                refused[f"{p.name}: {key}"] = refused.get(f"{p.name}: {key}", 0) + n
        return {"files": len(self.readers), "records": self.records,
                "truncated": sum(r.truncated for r in self.readers.values()),
                "truncated_bytes": sum(r.truncated_bytes for r in self.readers.values()),
                "corrupt_bytes": {p.name: r.corrupt_bytes for p, r in self.readers.items() if r.corrupt_bytes},
                "errors": {p.name: r.error for p, r in self.readers.items() if r.error},
                "refused": refused, "rrd": str(self.rrd) if self.rrd else None}


# ---------------------------------------------------------------------------- whole runs


def load_scenario_for(out: Path, scenario: Path | None) -> Scenario | None:
    """The run's scenario (``scenario``, else ``out/scenario.json``), or None."""
    from hysense.runtime.scenario import load_scenario

    path = scenario if scenario else out / "scenario.json"
    if not path.exists():
        return None
    try:
        return load_scenario(path)
    except Exception as exc:
        log.warning("no scenario for the layout: %s", exc)
        return None


def scene_of(sc: Scenario | None) -> Scene:
    if sc is None:
        return Scene()
    return Scene(classes=tuple(sc.sensor_model.classes), belief_targets=[t.id for t in sc.targets])


def rrd_parts(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.rrd"))


def rerun_exe() -> str | None:
    """The ``rerun`` command installed with this interpreter's rerun-sdk (else the one on PATH)."""
    import shutil
    import sys

    return shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def merge_parts(dst: Path, parts: list[Path]) -> str:
    """Merge Rerun files written by processes themselves into ``dst`` (``rerun rrd merge``)."""
    exe = rerun_exe()
    if exe is None:
        return "the rerun command is not installed"
    tmp = dst.with_suffix(".merging.rrd")
    env = dict(os.environ, CI=os.environ.get("CI", "true"))
    r = subprocess.run([exe, "rrd", "merge", "--continue-on-error", "-o", str(tmp), str(dst), *map(str, parts)],
                       capture_output=True, text=True, timeout=300, env=env)
    if r.returncode != 0 or not tmp.exists():
        return (r.stderr or r.stdout).strip()[-300:]
    tmp.replace(dst)
    return "ok"


def render(out: Path, run_id: str, files: list[Path] | None = None, rrd: Path | None = None,
           scenario: Path | None = None, viewer_url: str | None = None, follow: threading.Event | None = None,
           interval: float = 0.1, until: int | None = None, tab: str = "series",
           at_end: bool = False) -> dict[str, Any]:
    """Render the capture files of run directory ``out`` (or ``files``) into ``rrd`` (default
    ``out/run.rrd``). With ``follow``, keep rendering what the files gain until the event is set;
    ``until``: only the records of ticks up to it; ``tab``, ``at_end``: see make_blueprint."""
    from hysense.recorder.blueprint import make_blueprint

    rrd = rrd or out / "run.rrd"
    if rrd.exists():
        rrd.unlink()
    folder = out / "rrd"
    sc = load_scenario_for(out, scenario)
    bp = None
    if sc is not None:
        try:
            bp = make_blueprint(sc, tab=tab, at_end=at_end)
        except Exception as exc:
            log.warning("no blueprint: %s", exc)
    r = Renderer(run_id, rrd, viewer_url, bp, scene_of(sc), until)

    def add_all() -> None:
        if files is not None:
            for f in files:
                r.add(f)
        elif folder.is_dir():
            r.scan(folder)

    add_all()
    if follow is not None:
        while not follow.wait(interval):
            add_all()
            r.pump()
        add_all()
    r.pump(final=True)
    summary = r.close()
    parts = rrd_parts(folder) if files is None and folder.is_dir() and until is None else []
    if parts:
        summary["merged"] = merge_parts(rrd, parts)
    return summary


def render_files(files: list[Path], rrd: Path, run_id: str) -> dict[str, Any]:
    """Some capture files into ``rrd`` (no blueprint): a node started by hand, ``hysense inspect``."""
    r = Renderer(run_id, rrd)
    for f in files:
        r.add(f)
    r.pump(final=True)
    return r.close()

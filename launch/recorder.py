"""The recorder: renders the capture files of a run into one Rerun recording (DESIGN §9).

Nodes do not import rerun; each captures its calls to ``DIR/rrd/{role}-{id}-{inc}.hsrec``
(``runtime/capture.py``). This is the one process that imports rerun. It opens one
``rr.RecordingStream("hysense", recording_id=RUN)``, sends the default blueprint
(``launch/blueprint.py``) as the active and default one, and replays every capture file into the
stream:

- with ``--follow`` it scans ``DIR/rrd`` every ``--interval`` seconds (0.1) while the run goes on (new files
  too: a restarted process has a new incarnation), so that the ticks are rendered during the run and
  a live viewer (``--viewer URL``) sees them; it finishes when its standard input closes (the launcher
  closes it after the fleet has exited, or dies), reads what is left, drops cut last records and exits;
- without, it renders what the files hold and exits (``hysense render DIR`` after the fact, or for
  capture files copied from other machines).

For each capture file it logs the static entity ``processes/{role}/{id}/{incarnation}`` (role, id,
incarnation, pid, host from the file's header), so that the recording tells who logged. Output:
``DIR/run.rrd`` (``-o`` to change), then any ``DIR/rrd/*.rrd`` (a process that wrote Rerun itself)
merged in with ``rerun rrd merge``. The last line on standard output is a JSON summary (files,
records, truncated, errors, rrd).

The launcher starts it with ``--idle`` (SCHED_IDLE) unless a live viewer watches: it runs only on
the CPU the lockstep processes leave idle while they wait for each other. A record that cannot be evaluated is counted
and skipped; a file that cannot be read is reported and the others still render.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

from runtime.capture import SUFFIX, CaptureError, CaptureReader, evaluate
from runtime.recording import APP_ID, process_entity

log = logging.getLogger("hysense.recorder")


class Renderer:
    """One rerun stream fed from capture files. ``rr`` is imported here (the only place a run does)."""

    def __init__(self, run_id: str, rrd: Path | None, viewer_url: str | None = None, blueprint: Any = None):
        import rerun as rr

        rr.set_strict_mode(True)  # what rerun refuses raises, and the record is counted as skipped
        self.rr = rr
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
        self.readers: dict[Path, CaptureReader] = {}
        self._times: list[Any] | None = None
        self.records = 0
        self.skipped: Counter[str] = Counter()

    # ------------------------------------------------------------------ replay
    def add(self, path: Path) -> None:
        if path not in self.readers:
            self.readers[path] = CaptureReader(path)

    def scan(self, folder: Path) -> None:
        for p in sorted(folder.glob(f"*{SUFFIX}")):
            self.add(p)

    def pump(self, final: bool = False) -> int:
        """Replay what every file gained since the last call; the number of records replayed."""
        n = 0
        for path, r in self.readers.items():
            had_header = r.header is not None
            recs = r.read(final=final)
            if not had_header and r.header is not None:
                self._announce(r.header)
            for rec in recs:
                self.apply(rec, path.name)
                n += 1
        self.records += n
        return n

    def _announce(self, h: dict[str, Any]) -> None:
        try:
            self.rec.log(process_entity(h["role"], h["id"], h["incarnation"]),
                         self.rr.AnyValues(role=str(h["role"]), id=str(h["id"]), incarnation=int(h["incarnation"]),
                                           pid=int(h["pid"]), host=str(h.get("host", ""))), static=True)
        except Exception as exc:
            self.skipped[f"header: {type(exc).__name__}"] += 1

    def _set_times(self, times: Any) -> None:
        if times == self._times:
            return
        self.rec.reset_time()
        for tl, kind, value in times:
            if kind not in ("sequence", "duration", "timestamp"):
                raise CaptureError(f"time kind {kind!r}")
            self.rec.set_time(str(tl), **{kind: value})
        self._times = times

    def apply(self, rec: Any, source: str = "") -> None:
        """One capture record onto the stream; a bad one is counted in ``skipped`` and changes nothing."""
        try:
            if not isinstance(rec, list) or not rec:
                raise CaptureError("not a record")
            if rec[0] == "log" and len(rec) == 5:
                _, path, times, expr, static = rec
                value = evaluate(expr, self.rr)
                if not static:
                    self._set_times(times)
                self.rec.log(str(path), value, static=bool(static))
            elif rec[0] == "cols" and len(rec) == 4:
                _, path, indexes, columns = rec
                cols = evaluate(columns, self.rr)
                if isinstance(cols, list):
                    flat: list[Any] = []
                    for c in cols:
                        flat.extend([c] if isinstance(c, self.rr.ComponentColumn) else c)
                    cols = flat
                self.rec.send_columns(str(path), indexes=evaluate(indexes, self.rr), columns=cols)
            else:
                raise CaptureError(f"unknown record {str(rec[0])[:20]!r}")
        except Exception as exc:
            self.skipped[f"{type(exc).__name__}: {str(exc)[:80]}"] += 1
            if sum(self.skipped.values()) <= 5:
                log.warning("%s: record skipped: %s: %s", source, type(exc).__name__, exc)

    def close(self) -> dict[str, Any]:
        try:
            self.rec.flush(timeout_sec=30.0)
        except Exception as exc:
            log.warning("recording flush failed: %s", exc)
        try:
            self.rec.disconnect()
        except Exception as exc:
            log.warning("recording close failed: %s", exc)
        return {"files": len(self.readers), "records": self.records,
                "truncated": sum(r.truncated for r in self.readers.values()),
                "errors": {p.name: r.error for p, r in self.readers.items() if r.error},
                "skipped": dict(self.skipped), "rrd": str(self.rrd) if self.rrd else None}


# ---------------------------------------------------------------------------- whole runs


def load_blueprint(scenario: Path | None) -> Any:
    """The default blueprint for the run's scenario file (None without one, or if it cannot be made)."""
    if scenario is None or not scenario.exists():
        return None
    try:
        from launch.blueprint import make_blueprint
        from runtime.scenario import load_scenario

        return make_blueprint(load_scenario(scenario))
    except Exception as exc:
        log.warning("no blueprint: %s", exc)
        return None


def rrd_parts(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.rrd"))


def merge_parts(dst: Path, parts: list[Path]) -> str:
    """Merge Rerun files written by processes themselves into ``dst`` (``rerun rrd merge``)."""
    from launch.run import rerun_exe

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
           interval: float = 0.1) -> dict[str, Any]:
    """Render the capture files of run directory ``out`` (or ``files``) into ``rrd`` (default
    ``out/run.rrd``). With ``follow``, keep rendering what the files gain until the event is set."""
    rrd = rrd or out / "run.rrd"
    if rrd.exists():
        rrd.unlink()
    folder = out / "rrd"
    r = Renderer(run_id, rrd, viewer_url, load_blueprint(scenario if scenario else out / "scenario.json"))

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
    parts = rrd_parts(folder) if files is None and folder.is_dir() else []
    if parts:
        summary["merged"] = merge_parts(rrd, parts)
    return summary


def render_files(files: list[Path], rrd: Path, run_id: str) -> dict[str, Any]:
    """A process's own capture files into ``rrd`` (no blueprint): for a node started by hand."""
    r = Renderer(run_id, rrd)
    for f in files:
        r.add(f)
    r.pump(final=True)
    return r.close()


def _stdin_closed(ev: threading.Event) -> None:
    """Set ``ev`` when standard input ends (raw reads: a buffered reader's lock would stop the
    interpreter's exit while this daemon thread waits in it)."""
    try:
        while os.read(0, 4096):
            pass
    except OSError:
        pass
    ev.set()


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("dir", type=Path, help="the run directory (its rrd/ holds the capture files)")
    ap.add_argument("--run-id", default=None, help="recording id (default: from the files, else the directory name)")
    ap.add_argument("-o", "--output", type=Path, default=None, help="the .rrd to write (default DIR/run.rrd)")
    ap.add_argument("--files", type=Path, nargs="+", default=None, help="only these capture files")
    ap.add_argument("--scenario", type=Path, default=None,
                    help="scenario for the blueprint (default DIR/scenario.json)")
    ap.add_argument("--viewer", default=None, metavar="URL", help="also stream to a Rerun viewer at this gRPC URL")
    ap.add_argument("--follow", action="store_true", help="render while the files grow, until stdin closes")
    ap.add_argument("--interval", type=float, default=0.1, help="seconds between scans with --follow")
    ap.add_argument("--nice", type=int, default=0, help="lower this process's priority by N first")
    ap.add_argument("--idle", action="store_true",
                    help="run at the idle scheduling priority (SCHED_IDLE; nice 19 where there is none)")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "render", help="render a run's capture files (DIR/rrd/*.hsrec) into DIR/run.rrd",
        description="What the launcher's recorder does during a run, after the fact: e.g. for capture files "
                    "copied from other machines, or a run whose launcher was killed. Prints a JSON summary.")
    add_arguments(p)
    p.set_defaults(func=cmd_render)
    return p


def cmd_render(a: argparse.Namespace) -> int:
    if a.idle:
        try:  # run only on CPU time nobody else wants (threads started later inherit it)
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except (AttributeError, OSError):
            a.nice = max(a.nice, 19)
    if a.nice > 0:
        try:
            os.nice(a.nice)
        except OSError:
            pass
    if not a.dir.is_dir():
        sys.stderr.write(f"hysense render: {a.dir}: not a directory\n")
        return 2
    run_id = a.run_id or _run_id_from(a.dir, a.files) or a.dir.name
    ev: threading.Event | None = None
    if a.follow:
        ev = threading.Event()
        threading.Thread(target=_stdin_closed, args=(ev,), daemon=True, name="stdin-watch").start()
        for sig in (signal.SIGTERM, signal.SIGINT):  # the launcher gone or asking: finish, do not die
            signal.signal(sig, lambda *_: ev.set())
    t0 = time.monotonic()
    summary = render(a.dir, run_id, a.files, a.output, a.scenario, a.viewer, ev, a.interval)
    summary["seconds"] = round(time.monotonic() - t0, 3)
    sys.stdout.write(json.dumps(summary) + "\n")
    sys.stdout.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m launch.recorder",
                                 description="Render a run's capture files into one .rrd")
    add_arguments(ap)
    ap.add_argument("--log-level", default="WARNING")
    a = ap.parse_args(argv)
    logging.basicConfig(level=a.log_level.upper(), format="%(asctime)s recorder %(levelname)s %(message)s")
    code = cmd_render(a)
    # The file is complete (flushed and closed) and the summary written: skip the interpreter's
    # teardown, which with rerun and pyarrow loaded takes 0.1-0.2 s that the launcher would wait for.
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)


def _run_id_from(folder: Path, files: list[Path] | None) -> str | None:
    for f in files or sorted((folder / "rrd").glob(f"*{SUFFIX}")):
        r = CaptureReader(f)
        r.read()
        r.close()
        if r.header and isinstance(r.header.get("run"), str):
            return r.header["run"]
    return None


if __name__ == "__main__":
    sys.exit(main())

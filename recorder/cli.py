"""``python -m hysense.recorder DIR``: render a run's capture files into one Rerun recording.

The one process of a run that imports rerun. The launcher starts it like any process (with
``--follow``, and ``--idle`` unless a live viewer watches: SCHED_IDLE, so that it runs only on the
CPU the lockstep processes leave while they wait for each other); ``hysense render DIR`` runs it
after the fact (capture files copied from other machines, a run whose launcher was killed), and a
node started by hand runs it on its own file at close (runtime/recording.py).

- with ``--follow`` it scans ``DIR/rrd`` every ``--interval`` seconds (0.1) while the run goes on (new
  files too: a restarted process has a new incarnation), so that the ticks are rendered during the
  run and a live viewer (``--viewer URL``) sees them; it finishes when its standard input closes (the
  launcher closes it after the fleet has exited, or dies) or on SIGTERM/SIGINT, reads what is left,
  drops cut last records and exits;
- without, it renders what the files hold and exits.

Output: ``DIR/run.rrd`` (``-o`` to change), then any ``DIR/rrd/*.rrd`` (a process started by hand
that rendered its own file) merged in with ``rerun rrd merge``. The last line on standard output is
a JSON summary (files, records, truncated, errors, refused, rrd, seconds); refused records are also
logged on standard error, the first of each kind.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from hysense.runtime.recording import SUFFIX, RecordReader

log = logging.getLogger("hysense.recorder")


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
    ap.add_argument("-o", "--out", "--output", dest="output", type=Path, default=None,
                    help="the .rrd to write (default DIR/run.rrd)")
    ap.add_argument("--files", type=Path, nargs="+", default=None, help="only these capture files")
    ap.add_argument("--scenario", type=Path, default=None,
                    help="scenario for the blueprint (default DIR/scenario.json)")
    ap.add_argument("--viewer", default=None, metavar="URL", help="also stream to a Rerun viewer at this gRPC URL")
    ap.add_argument("--follow", action="store_true", help="render while the files grow, until stdin closes")
    ap.add_argument("--interval", type=float, default=0.1, help="seconds between scans with --follow")
    ap.add_argument("--until", type=int, default=None, metavar="K",
                    help="only what happened up to tick K (the recording as a live viewer saw it at K)")
    ap.add_argument("--tab", choices=("series", "progress", "beliefs", "legend"), default="series",
                    help="the right-hand tab the layout opens on")
    ap.add_argument("--at-end", action="store_true", help="the layout opens on the last tick")
    ap.add_argument("--nice", type=int, default=0, help="lower this process's priority by N first")
    ap.add_argument("--idle", action="store_true",
                    help="run at the idle scheduling priority (SCHED_IDLE; nice 19 where there is none)")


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
        sys.stderr.write(f"recorder: {a.dir}: not a directory\n")
        return 2
    run_id = a.run_id or _run_id_from(a.dir, a.files) or a.dir.name
    ev: threading.Event | None = None
    if a.follow:
        ev = threading.Event()
        threading.Thread(target=_stdin_closed, args=(ev,), daemon=True, name="stdin-watch").start()
        for sig in (signal.SIGTERM, signal.SIGINT):  # the launcher gone or asking: finish, do not die
            signal.signal(sig, lambda *_: ev.set())
    from hysense.recorder.session import render  # (rerun is imported here: after the signals are handled)

    t0 = time.monotonic()
    summary = render(a.dir, run_id, a.files, a.output, a.scenario, a.viewer, ev, a.interval, until=a.until,
                     tab=a.tab, at_end=a.at_end)
    summary["seconds"] = round(time.monotonic() - t0, 3)
    sys.stdout.write(json.dumps(summary) + "\n")
    sys.stdout.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hysense render",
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
        r = RecordReader(f)
        r.read()
        r.close()
        if r.header is not None:
            return r.header.run
    return None


if __name__ == "__main__":
    sys.exit(main())

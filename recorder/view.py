"""``hysense view RUN``: a run's recording in Rerun's web viewer, served from this machine.

Most runs happen on machines without a display. This command serves RUN's ``run.rrd`` (RUN is a run
directory or an ``.rrd`` file; a run directory without ``run.rrd`` is rendered from its capture files
first) with the ``rerun`` command's own web server: ``rerun --serve-web --bind ADDR --port G
--web-viewer-port W --renderer webgl RRD``. The browser loads the viewer from port W and reads the
recording over gRPC from port G, so both must be reachable from it. Both bind to 127.0.0.1 unless
``--bind`` says otherwise (``rerun`` alone binds to every interface); from another machine, forward the
two ports over ssh (the command prints the line to type).

The URL it prints selects the WebGL renderer (``&renderer=webgl``): the default WebGPU renderer fails
on a software adapter (a headless browser, a machine without a GPU), WebGL works everywhere. The
recording carries the ready layout (recorder/blueprint.py), so the viewer opens on it.

``--live`` serves no file: a gRPC proxy and the web viewer that a run's recorder streams into
(``hysense run --web-viewer``). It first writes one JSON line to standard output, ``{"grpc": URL,
"url": URL}``, then the same lines as ``hysense view``, and serves until SIGTERM, SIGINT or the end of
its standard input.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TextIO
from urllib.parse import quote

from hysense.recorder.command import Parser, UsageError, run

WEB_PORT = 9090  # rerun's defaults
GRPC_PORT = 9876
RENDERERS = ("webgl", "webgpu")


def grpc_url(host: str, port: int) -> str:
    """The gRPC address the viewer reads the recording from."""
    return f"rerun+http://{_url_host(host)}:{port}/proxy"


def web_url(host: str, web_port: int, grpc_port: int, renderer: str = "webgl") -> str:
    """The page to open: the web viewer, told where the recording is and which renderer to use."""
    return (f"http://{_url_host(host)}:{web_port}/?url={quote(grpc_url(host, grpc_port), safe='')}"
            f"&renderer={renderer}")


def ssh_recipe(web_port: int, grpc_port: int) -> str:
    """The one line that forwards both ports from a workstation to this machine."""
    host = socket.gethostname() or "THIS_HOST"
    return f"ssh -N -L {web_port}:127.0.0.1:{web_port} -L {grpc_port}:127.0.0.1:{grpc_port} USER@{host}"


def _url_host(host: str) -> str:
    """The host a browser on this machine (or at the end of an ssh forward) uses: loopback when the
    server listens on every interface."""
    if host in ("0.0.0.0", "::", ""):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def _free(host: str, port: int) -> bool:
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, port))
        return True
    except OSError:
        return False


def pick_port(host: str, wanted: int) -> int:
    """``wanted`` if it is free on ``host`` (0: any), else a free one."""
    if wanted and _free(host, wanted):
        return wanted
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((_url_host(host).strip("[]"), port), timeout=0.5):
            return True
    except OSError:
        return False


def start_server(rrd: Path | None, bind: str, web_port: int, grpc_port: int, renderer: str = "webgl",
                 timeout: float = 60.0) -> subprocess.Popen:
    """Start ``rerun --serve-web`` (serving ``rrd``, or a proxy when None) and wait until both of its
    ports accept connections. Raises RuntimeError if the command is missing or does not come up."""
    from hysense.recorder.session import rerun_exe

    exe = rerun_exe()
    if exe is None:
        raise RuntimeError("the rerun command is not installed (it comes with the rerun-sdk package)")
    argv = [exe, "--serve-web", "--bind", bind, "--port", str(grpc_port), "--web-viewer-port", str(web_port),
            "--renderer", renderer, *([str(rrd)] if rrd is not None else [])]
    env = dict(os.environ, BROWSER="true")  # serve only: never open a browser here
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, env=env)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace").strip() if proc.stderr else ""
            raise RuntimeError(f"rerun --serve-web exited ({proc.returncode}): {err[-300:]}")
        if _listening(bind, grpc_port) and _listening(bind, web_port):
            threading.Thread(target=_drain, args=(proc,), daemon=True).start()
            return proc
        time.sleep(0.1)
    stop_server(proc)
    raise RuntimeError(f"rerun --serve-web did not listen on ports {grpc_port} and {web_port} within {timeout:g} s")


def _drain(proc: subprocess.Popen) -> None:
    """Read the server's log so that a full pipe never stalls it (its lines are rerun's own)."""
    assert proc.stderr is not None
    for _ in proc.stderr:
        pass


def stop_server(proc: subprocess.Popen) -> None:
    """End the server's whole process group (the ``rerun`` wrapper and the binary it starts)."""
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue


def resolve_rrd(target: Path) -> Path:
    """The recording to serve for RUN: an ``.rrd`` file, or a run directory's ``run.rrd`` (rendered
    from its capture files first if it has none)."""
    if target.is_file():
        if target.suffix != ".rrd":
            raise UsageError(f"{target}: expected a run directory or an .rrd file")
        return target
    if not target.is_dir():
        raise UsageError(f"{target}: no such run directory or .rrd file")
    rrd = target / "run.rrd"
    if rrd.exists():
        return rrd
    if not any((target / "rrd").glob("*.hsrec")):
        raise UsageError(f"{target}: holds neither run.rrd nor capture files (rrd/*.hsrec); was it run with "
                         "--no-record?")
    from hysense.recorder.cli import _run_id_from
    from hysense.recorder.session import render

    print(f"rendering {target}/rrd into {rrd} first", file=sys.stderr)
    render(target, _run_id_from(target, None) or target.name, rrd=rrd)
    return rrd


def announce(what: str, bind: str, web_port: int, grpc_port: int, renderer: str, out: TextIO = sys.stdout) -> None:
    print(f"serving {what} with Rerun's web viewer (bound to {bind})", file=out)
    print(f"  open:   {web_url(bind, web_port, grpc_port, renderer)}", file=out)
    print(f"  remote: {ssh_recipe(web_port, grpc_port)}   (then open the URL above on your machine)",
          file=out)
    print("  Ctrl-C stops it", file=out)
    out.flush()


def _wait(proc: subprocess.Popen, live: bool) -> None:
    """Serve until the server ends, SIGTERM/SIGINT, or (``live``) standard input closes."""
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    if live:
        def watch() -> None:
            try:
                while os.read(0, 4096):
                    pass
            except OSError:
                pass
            done.set()

        threading.Thread(target=watch, daemon=True).start()
    while not done.wait(0.5):
        if proc.poll() is not None:
            print(f"hysense view: the rerun server exited ({proc.returncode})", file=sys.stderr)
            return


def cmd_view(a: argparse.Namespace) -> int:
    if a.live == (a.run is not None):
        raise UsageError("give either RUN (a run directory or .rrd file) or --live")
    rrd = None if a.live else resolve_rrd(a.run)
    try:
        socket.getaddrinfo(a.bind, None)
    except OSError:
        raise UsageError(f"--bind {a.bind}: not an address of this machine") from None
    web = pick_port(a.bind, a.web_port)
    grpc = pick_port(a.bind, a.grpc_port)
    if grpc == web:
        grpc = pick_port(a.bind, 0)
    try:
        proc = start_server(rrd, a.bind, web, grpc, a.renderer)
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    try:
        if a.live:  # for the launcher: where the recorder streams to, where a browser looks
            sys.stdout.write(json.dumps({"grpc": grpc_url(a.bind, grpc),
                                         "url": web_url(a.bind, web, grpc, a.renderer)}) + "\n")
            sys.stdout.flush()
        announce("the live run" if a.live else str(rrd), a.bind, web, grpc, a.renderer,
                 out=sys.stderr if a.live else sys.stdout)
        _wait(proc, a.live)
    finally:
        stop_server(proc)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="hysense view", description="Serve a run's recording with Rerun's web viewer, bound to 127.0.0.1 "
                "unless --bind says otherwise; prints the URL to open and the ssh line that reaches it.")
    ap.add_argument("run", type=Path, nargs="?", help="a run directory (its run.rrd) or an .rrd file")
    ap.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                    help="the address both ports listen on (default 127.0.0.1: this machine only; 0.0.0.0: every "
                         "interface)")
    ap.add_argument("--web-port", type=int, default=WEB_PORT, metavar="P",
                    help=f"the web viewer's HTTP port (default {WEB_PORT}; a free one if taken; 0: any)")
    ap.add_argument("--grpc-port", type=int, default=GRPC_PORT, metavar="P",
                    help=f"the port the viewer reads the recording from (default {GRPC_PORT}; a free one if taken)")
    ap.add_argument("--renderer", choices=RENDERERS, default="webgl",
                    help="the browser's renderer (default webgl; webgpu fails on software adapters)")
    ap.add_argument("--live", action="store_true",
                    help="serve no file: a proxy for a run's recorder to stream into (hysense run --web-viewer)")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    for name in ("web_port", "grpc_port"):
        if not 0 <= getattr(a, name) <= 65535:
            print(f"hysense: --{name.replace('_', '-')}: expected 0..65535", file=sys.stderr)
            return 2
    return run(cmd_view, a)


if __name__ == "__main__":
    sys.exit(main())

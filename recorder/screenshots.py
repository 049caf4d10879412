"""``hysense screenshots RUN --ticks 40,100,186 [--tabs series,beliefs,legend] -o DIR``: what a person
sees when RUN's recording opens in the desktop viewer, at a few ticks.

For each tick k the run's capture files are rendered again with only what happened up to k
(``python -m hysense.recorder RUN --until k --at-end``: the recording a live viewer had at tick k, opening
on its last tick and on the given right-hand tab), and the real viewer takes a screenshot of
it: ``rerun --renderer vulkan --window-size WxH --screenshot-to DIR/tick-k.png``. The viewer runs
on a private ``Xvfb`` (a free display number, stopped at the end) whose screen is larger than the
window, so that the pointer (at the screen's centre) hovers over nothing; ``--display`` uses
another one. On a machine without a GPU, Mesa's software Vulkan draws. Missing packages are named
before anything starts (Debian: ``apt-get install xvfb mesa-vulkan-drivers``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hysense.recorder.session import render, rerun_exe
from hysense.runtime.recording import RecordReader


def _run_id(run: Path) -> str:
    for f in sorted((run / "rrd").glob("*.hsrec")):
        r = RecordReader(f)
        r.read()
        r.close()
        if r.header is not None:
            return r.header.run
    return run.name


APT = {"Xvfb": "xvfb", "software Vulkan (Mesa's lavapipe)": "mesa-vulkan-drivers"}


def missing_packages(display: str | None) -> list[str]:
    """The Debian packages this command needs that are not installed: Xvfb (unless ``--display``
    names a display) and a Vulkan driver (Mesa's software one on a machine without a GPU)."""
    import glob
    import shutil

    missing = []
    if not display and shutil.which("Xvfb") is None:
        missing.append(APT["Xvfb"])
    icds = [p for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d") for p in glob.glob(f"{d}/*.json")]
    if not icds and not os.environ.get("VK_ICD_FILENAMES") and not os.environ.get("VK_DRIVER_FILES"):
        missing.append(APT["software Vulkan (Mesa's lavapipe)"])
    return missing


def _xvfb(display: str | None) -> tuple[subprocess.Popen | None, str]:
    """``display``, else a private Xvfb (the process to stop, and its display)."""
    if display:
        return None, display
    for n in range(140, 200):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            p = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "4000x2600x24"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
            for _ in range(50):
                if Path(f"/tmp/.X11-unix/X{n}").exists():
                    return p, f":{n}"
                time.sleep(0.1)
            p.kill()
            p.wait()
    raise RuntimeError("no display: set DISPLAY or install Xvfb")


def screenshot(rrd: Path, png: Path, display: str, size: str, timeout: float = 300.0) -> None:
    exe = rerun_exe()
    if exe is None:
        raise RuntimeError("the rerun command is not installed")
    env = dict(os.environ, DISPLAY=display, WGPU_BACKEND=os.environ.get("WGPU_BACKEND", "vulkan"))
    r = subprocess.run([exe, "--renderer", "vulkan", "--window-size", size, "--screenshot-to", str(png), str(rrd)],
                       env=env, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if not png.exists():
        raise RuntimeError(f"the viewer wrote no screenshot (exit {r.returncode}): {r.stderr.strip()[-400:]}")


def _shrink(png: Path, width: int) -> None:
    from PIL import Image  # (matplotlib's dependency)

    with Image.open(png) as im:
        if im.width > width:
            im.resize((width, round(im.height * width / im.width)), Image.Resampling.LANCZOS).save(png, optimize=True)


def main(argv: list[str] | None = None) -> int:
    from hysense.recorder.command import Parser

    ap = Parser(prog="hysense screenshots", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a run directory (its rrd/ holds the capture files)")
    ap.add_argument("--ticks", required=True, help="comma-separated ticks, e.g. 40,100,186")
    ap.add_argument("--tabs", default="", help="the right-hand tab for each tick (series, progress, beliefs, legend)")
    ap.add_argument("-o", "--out", type=Path, required=True, help="where tick-K.png go")
    ap.add_argument("--prefix", default="tick-", help="file name prefix")
    ap.add_argument("--size", default="1600x1000", help="the viewer's window size")
    ap.add_argument("--display", default=None, help="an X display to use instead of a private Xvfb")
    ap.add_argument("--width", type=int, default=None,
                    help="scale each picture down to this width in pixels (the viewer draws at 2 pixels a point)")
    a = ap.parse_args(argv)
    try:
        ticks = [int(x) for x in a.ticks.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--ticks: expected integers, got {a.ticks!r}")
    tabs = [x.strip() for x in a.tabs.split(",")] if a.tabs else []
    if not (a.run / "rrd").is_dir():
        ap.error(f"{a.run}: no rrd/ folder of capture files")
    missing = missing_packages(a.display)
    if missing:
        ap.error(f"the desktop viewer needs a display and a Vulkan driver here: apt-get install {' '.join(missing)} "
                 "(or hysense view RUN for the web viewer)")
    a.out.mkdir(parents=True, exist_ok=True)
    run_id = _run_id(a.run)
    xvfb, display = _xvfb(a.display)
    try:
        with tempfile.TemporaryDirectory(prefix="hysense-shots-") as tmp:
            for i, k in enumerate(ticks):
                tab = tabs[i] if i < len(tabs) and tabs[i] else "series"
                rrd = Path(tmp) / f"cut-{k}.rrd"
                summary = render(a.run, run_id, rrd=rrd, until=k, tab=tab, at_end=True)
                if summary["refused"] or summary["errors"]:
                    print(f"tick {k}: {summary['refused']} {summary['errors']}", file=sys.stderr)
                png = a.out / f"{a.prefix}{k}.png"
                screenshot(rrd, png, display, a.size)
                if a.width:
                    _shrink(png, a.width)
                print(png)
    finally:
        if xvfb is not None:
            xvfb.terminate()
            xvfb.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())

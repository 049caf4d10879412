"""``hysense view RUN`` in a real browser: a short recorded run served with Rerun's web viewer, opened
in headless Chromium (WebGL on its software renderer), and the picture checked to be the map.

The test waits for the page to load and draw, taking a screenshot every few seconds, until the map
panel shows the targets' outlines (red: grounded, green: airborne: colours nothing else on the page
has) or a bounded wait ends; an error page, the welcome screen or a blank canvas never shows them.
``HYSENSE_WEB_SHOT=PATH`` keeps the last screenshot there (docs/img/web-view.png is made so).
Without Chromium the test is skipped, unless ``HYSENSE_NEED_BROWSER`` is set (CI, ``.ci/run``,
installs Chromium and sets it, so that there it fails instead).
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests import launchkit
from tests.browser import Browser, chromium_exe, image

GROUNDED = (220, 60, 60)  # recorder/render.py: the target outlines' colours
AIRBORNE = (60, 190, 80)
WAIT = 480.0  # s: the longest the page may take to load and draw on a loaded 2-core machine


def _near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 28) -> np.ndarray:
    return np.all(np.abs(img.astype(int) - np.array(rgb)) <= tol, axis=-1)


def map_shown(img: np.ndarray) -> tuple[bool, dict[str, int]]:
    """Whether the map panel (the left 60 % of the page, below the top bar, above the tables) shows
    target outlines of both kinds, and how many pixels of each."""
    h, w, _ = img.shape
    panel = img[int(0.06 * h):int(0.72 * h), : int(0.6 * w)]
    counts = {"grounded": int(_near(panel, GROUNDED).sum()), "airborne": int(_near(panel, AIRBORNE).sum()),
              "distinct": int(len(np.unique(panel.reshape(-1, 3)[::7], axis=0)))}
    return counts["grounded"] >= 20 and counts["airborne"] >= 20 and counts["distinct"] > 50, counts


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("webview")
    r = launchkit.run([launchkit.PAPER, "--robots", "2", "--seed", "0", "--set", "world.time_limit=8",
                       "--set", "world.step_timeout=30"], tmp, "webview", timeout=300)
    assert (r.out / "run.rrd").exists(), r.stderr[-2000:]
    return r.out


def _start_view(run: Path) -> tuple[subprocess.Popen, str]:
    """Start ``hysense view RUN`` on free ports; the process and the URL it printed."""
    proc = subprocess.Popen([sys.executable, "-m", "hysense.launch", "view", str(run), "--web-port", "0",
                             "--grpc-port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            cwd=launchkit.REPO)
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    seen: list[str] = []
    end = time.monotonic() + 120
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        m = re.search(r"open:\s+(\S+)", line)
        if m:
            return proc, m.group(1)
    _stop(proc)
    raise AssertionError(f"hysense view printed no URL: {''.join(seen)} {proc.stderr.read() if proc.stderr else ''}")


def _stop(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=20)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)


def test_view_prints_a_loopback_webgl_url_and_the_ssh_recipe(recorded_run: Path) -> None:
    proc, url = _start_view(recorded_run)
    try:
        assert url.startswith("http://127.0.0.1:") and url.endswith("&renderer=webgl")
        assert "url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url
        out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout if shutil.which("ss") else ""
        ports = re.findall(r":(\d+)", url.split("?")[0]) + re.findall(r"%3A(\d+)%2Fproxy", url)
        for port in ports:  # both listen on loopback only
            listening = [ln for ln in out.splitlines() if re.search(rf":{port}\s", ln)]
            assert not out or (listening and all("127.0.0.1" in ln for ln in listening)), (port, listening)
    finally:
        _stop(proc)
    assert proc.returncode == 0


def test_view_refuses_a_missing_run(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hysense.launch", "view", str(tmp_path / "nope")], capture_output=True,
                       text=True, timeout=60, cwd=launchkit.REPO)
    assert r.returncode == 2 and r.stderr.startswith("hysense: ") and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(WAIT + 300)
def test_the_web_viewer_shows_the_map_in_headless_chromium(recorded_run: Path, tmp_path: Path) -> None:
    if chromium_exe() is None:
        if os.environ.get("HYSENSE_NEED_BROWSER"):
            pytest.fail("no Chromium, and HYSENSE_NEED_BROWSER is set")
        pytest.skip("no Chromium (Debian: apt-get install chromium)")
    proc, url = _start_view(recorded_run)
    keep = os.environ.get("HYSENSE_WEB_SHOT")
    shot = tmp_path / "web-view.png"
    counts: dict[str, int] = {}
    try:
        with Browser(1600, 1000) as b:
            b.open(url)
            end = time.monotonic() + WAIT
            ok, last = False, None
            while time.monotonic() < end:
                time.sleep(3.0)
                png = b.screenshot()
                shot.write_bytes(png)
                ok, counts = map_shown(image(png))
                if ok and (last == png or not keep):  # for the kept picture: until the page stops changing
                    break
                last = png if ok else None
            title = b.evaluate("document.title")
    finally:
        _stop(proc)
    if keep:
        shutil.copyfile(shot, keep)
    assert ok, f"the map did not show within {WAIT:g} s (pixels {counts}, title {title!r}); last picture: {shot}"


def test_map_shown_tells_the_map_from_a_blank_or_error_page() -> None:
    blank = np.full((1000, 1600, 3), 13, dtype=np.uint8)
    assert not map_shown(blank)[0]
    error = blank.copy()
    error[400:420, 200:900] = (255, 80, 80)  # a red error banner only
    assert not map_shown(error)[0]
    drawn = np.random.default_rng(0).integers(0, 255, size=(1000, 1600, 3), dtype=np.uint8)
    drawn[200:205, 100:300] = GROUNDED
    drawn[300:305, 100:300] = AIRBORNE
    assert map_shown(drawn)[0]


def test_live_mode_gives_the_launcher_a_loopback_proxy_and_ends_with_its_stdin() -> None:
    """``hysense run --web-viewer``'s half: ``python -m hysense.recorder.view --live`` answers with the gRPC
    address the run's recorder streams to, listens there on loopback, and ends when the launcher's end
    of its standard input closes (a launcher that dies leaves no server behind)."""
    import socket

    from hysense.launch.viewer import spawn_web_viewer

    proc, grpc = spawn_web_viewer("127.0.0.1")
    try:
        m = re.fullmatch(r"rerun\+http://127\.0\.0\.1:(\d+)/proxy", grpc)
        assert m, grpc
        with socket.create_connection(("127.0.0.1", int(m.group(1))), timeout=5):
            pass
        assert proc.stdin is not None
        proc.stdin.close()
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)

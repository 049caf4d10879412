"""The code a sweep's runs execute: a snapshot of the packages, and the version of the checkout.

Every run of a sweep imports its packages from one copy (``DIR/code``, put first on the runs'
``PYTHONPATH``), so that all of them execute the same code while the working tree changes under a
long sweep, and a half-edited file cannot reach a run. The copy's content hash and ``git describe``
of the checkout go into every run's ``sweep.json`` and the summary.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


# what a run imports
PACKAGES = ("runtime", "world", "agents", "coordinator", "engine", "launch", "bench", "bridge", "recorder")


def snapshot_code(dst: Path, scenario: str | Path | None = None) -> tuple[Path, str, Path | None]:
    """Copy the packages a run executes (and the scenario file) to ``dst``. Returns the directory, a
    content hash of what was copied, and the scenario's copy."""
    import hashlib

    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    (dst / "hysense").mkdir()
    shutil.copy2(REPO / "hysense" / "__init__.py", dst / "hysense" / "__init__.py")
    for name in PACKAGES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, dst / "hysense" / name, ignore=ignore)
    scen_copy = None
    if scenario is not None:
        (dst / "scenarios").mkdir()
        scen_copy = dst / "scenarios" / Path(scenario).name
        shutil.copy2(scenario, scen_copy)
    h = hashlib.sha256()
    for f in sorted(p for p in dst.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(dst)).encode() + b"\0" + f.read_bytes())
    return dst, h.hexdigest()[:12], scen_copy


def code_version() -> str | None:
    """``git describe --always --dirty`` of the repository the runs execute (None outside a checkout):
    the working tree can change during a long sweep, so every run records the code it ran."""
    try:
        r = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None

"""``hysense export mcap RUN [-o FILE]``: a run as an MCAP file (bridge/mcap_export.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> None:
    e = sub.add_parser("export", help="export a run for other tools (mcap: ROS 2, Foxglove, rosbags, Rerun)")
    esub = e.add_subparsers(dest="format", required=True)
    m = esub.add_parser("mcap", help="the run as an MCAP file (profile ros2, CDR): docs/ROS2.md")
    m.add_argument("run", help="run directory (with run.rrd and scenario.json), or a run.rrd")
    m.add_argument("-o", "--out", metavar="FILE", help="where to write (default RUN/run.mcap)")
    m.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    m.set_defaults(func=_cmd_mcap)


def _cmd_mcap(a: argparse.Namespace) -> int:
    from hysense.bridge.mcap_export import ExportError, export_mcap

    src = Path(a.run)
    run_dir = src.parent if src.is_file() else src
    out = Path(a.out) if a.out else run_dir / "run.mcap"
    try:
        summary = export_mcap(src, out)
    except ExportError as exc:
        print(f"hysense: export mcap: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {out}: {summary['messages']} messages on {len(summary['topics'])} topics, "
              f"sim time {summary['start']:.2f}..{summary['end']:.2f} s")
    return 0


def cmd_inspect_mcap(path: Path, as_json: bool) -> int:
    """``hysense inspect RUN.mcap``: topics, types, counts and the time range."""
    from hysense.bridge.mcap_export import ExportError, format_mcap, inspect_mcap

    try:
        info = inspect_mcap(Path(path))
    except (ExportError, OSError, Exception) as exc:  # the mcap reader raises its own errors on a bad file
        print(f"hysense: inspect: {path}: not a readable MCAP file ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    print(json.dumps(info) if as_json else format_mcap(info))
    return 0

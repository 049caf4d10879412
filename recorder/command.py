"""What the recorder's ``hysense`` commands share (``hysense inspect``, ``hysense report``).

The launcher runs them as ``python -m hysense.recorder.inspect ARGS…`` and ``python -m hysense.recorder.report ARGS…``
(launch/cli.py, ``RECORDER_COMMANDS``), so that launch/ imports nothing of the recorder; they answer
as the launcher's own commands do: a bad argument or bad input is one line ``hysense: …`` on standard
error and exit status 2, an interrupt ``hysense: interrupted`` and status 1.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from typing import NoReturn


class UsageError(Exception):
    """Bad input to a command: reported as ``hysense: MESSAGE``, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line ``hysense: …`` and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"hysense: {message}\n")
        raise SystemExit(2)


def parser(command: str, description: str) -> Parser:
    """The parser of ``hysense COMMAND``."""
    return Parser(prog=f"hysense {command}", description=description)


def run(func: Callable[[argparse.Namespace], int], a: argparse.Namespace) -> int:
    """``func(a)``, with the launcher's exit statuses for bad input (2) and an interrupt (1)."""
    from hysense.runtime.scenario import ScenarioError

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    try:
        return int(func(a))
    except (ScenarioError, UsageError) as exc:
        print(f"hysense: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hysense: interrupted", file=sys.stderr)
        return 1

"""Shared CLI plumbing: one-line errors, exit codes, common options."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hil.errors import HilError

EXIT_OK = 0
EXIT_FAIL = 1  # the run worked but its verdict is negative (e.g. replay divergence)
EXIT_USAGE = 2  # bad input: config, CLI, frames, logs
EXIT_INVALID = 3  # `hil run`: the run finished and wrote every output, but its verdict says: not valid
EXIT_INTERRUPTED = 130


def run_main(body: Callable[[argparse.Namespace], int], parser: argparse.ArgumentParser,
             argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run ``body``; user errors become one line on stderr and exit code 2."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line usage error
        return int(exc.code or 0)
    try:
        return body(args)
    except HilError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=None, sort_keys=False))


def add_plant_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", default=None,
                   help="plant parameters YAML (default: config/plant.yaml)")


def add_dbc_args(p: argparse.ArgumentParser) -> None:
    """``--dbc FILE`` and ``--fd/--no-fd``: which DBC, hence which bus profile (resolve with
    :func:`hil.canbus.codec.dbc_path`)."""
    p.add_argument("--dbc", metavar="FILE", default=None,
                   help="DBC file (default: dbc/hil_ev.dbc, or dbc/hil_ev_fd.dbc with --fd)")
    p.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="the CAN FD profile: the same messages as CAN FD frames at the bit rates of "
                        "dbc/hil_ev_fd.dbc (default: classical CAN, or $HIL_CAN_FD=1)")


def add_controller_args(p: argparse.ArgumentParser, *, default: str | None = "smc-smdo") -> None:
    from hil.control import CONTROLLERS

    p.add_argument("--controller", "-c", default=default, metavar="NAME",
                   help=f"speed controller: {', '.join(CONTROLLERS)} (default: {default})")
    p.add_argument("--gains", default=None, metavar="SET",
                   help="gain set from config/controllers.yaml (default: the file's default, 'fair')")
    p.add_argument("--gains-file", default=None, metavar="FILE", help="gain sets YAML (default: config/controllers.yaml)")


def format_metrics(metrics: dict[str, float | None]) -> str:
    width = max(len(k) for k in metrics)
    lines = []
    for key, val in metrics.items():
        shown = "n/a (not exercised)" if val is None else f"{val:.4g}"
        lines.append(f"  {key:<{width}}  {shown}")
    return "\n".join(lines)

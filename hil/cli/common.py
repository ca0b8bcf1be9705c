"""Shared CLI plumbing: one-line errors, exit codes, common options."""

from __future__ import annotations

import argparse
import errno
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hil.errors import HilError

EXIT_OK = 0
EXIT_FAIL = 1  # the run worked but its verdict is negative (e.g. replay divergence)
EXIT_USAGE = 2  # bad input: config, CLI, frames, logs
EXIT_INVALID = 3  # `hil run`: the run finished and wrote every output, but its verdict says: not valid
EXIT_INTERRUPTED = 130  # SIGINT (128 + 2)
EXIT_TERMINATED = 143  # SIGTERM (128 + 15)


class OneLineParser(argparse.ArgumentParser):
    """argparse with its usage errors as one line (``prog: error: what``), exit 2; subparsers inherit it."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


def _number(text: str, *, integer: bool = False) -> float:
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def number(*, gt: float | None = None, ge: float | None = None, le: float | None = None,
           integer: bool = False) -> Callable[[str], Any]:
    """An argparse ``type=``: a finite number (int with ``integer``) within the given bounds."""

    def parse(text: str) -> float:
        value = _number(text, integer=integer)
        if gt is not None and not value > gt:
            raise argparse.ArgumentTypeError(f"{text!r}: must be > {gt:g}")
        if ge is not None and not value >= ge:
            raise argparse.ArgumentTypeError(f"{text!r}: must be >= {ge:g}")
        if le is not None and not value <= le:
            raise argparse.ArgumentTypeError(f"{text!r}: must be <= {le:g}")
        return value

    parse.__name__ = "integer" if integer else "number"  # argparse names the type in its message
    return parse


def run_main(body: Callable[[argparse.Namespace], int],
             parser: argparse.ArgumentParser | Callable[[], argparse.ArgumentParser],
             argv: Sequence[str] | None, *, prog: str | None = None) -> int:
    """Load the plugins (``HIL_PLUGINS``, ``--plugin``), parse ``argv`` and run ``body``; user errors become
    one line on stderr and exit code 2. ``parser`` may be a function that builds it: it is then built
    after the plugins are loaded, so its choices and help list what they registered."""
    from hil.plugins import load_plugins, plugins_in_argv

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        load_plugins(plugins_in_argv(argv))
    except HilError as exc:
        name = prog or (parser.prog if isinstance(parser, argparse.ArgumentParser) else "hil")
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not isinstance(parser, argparse.ArgumentParser):
        parser = parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line usage error
        return int(exc.code or 0)
    try:
        return body(args)
    except HilError as exc:
        print(f"{parser.prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        if exc.errno not in _DISK_ERRNOS:
            raise
        print(f"{parser.prog}: error: cannot write {exc.filename or 'an output'}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE


#: a full or read-only disk where some library writes a file itself (matplotlib, python-can writers)
_DISK_ERRNOS = (errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EIO, errno.EFBIG)


def check_outputs(args: argparse.Namespace, files: Sequence[str] = ("rrd", "can_log", "signals", "stats")) -> None:
    """Before any work: every output file option of ``args`` that is set can be written (one line if not)."""
    from hil.record.outputs import check_out_file

    for name in files:
        check_out_file(getattr(args, name, None), "--" + name.replace("_", "-"))


def print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=None, sort_keys=False))


def add_plant_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", default=None,
                   help="plant parameters YAML (default: config/plant.yaml)")


def add_dbc_args(p: argparse.ArgumentParser, *, secoc: bool = False) -> None:
    """``--dbc FILE`` and ``--fd/--no-fd`` (and with ``secoc`` ``--secoc-key FILE``): which DBC, hence which
    bus profile (resolve with :func:`hil.canbus.codec.dbc_path`)."""
    p.add_argument("--dbc", metavar="FILE", default=None,
                   help="DBC file (default: dbc/hil_ev.dbc, or dbc/hil_ev_fd.dbc with --fd)")
    p.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="the CAN FD profile: the same messages as CAN FD frames at the bit rates of "
                        "dbc/hil_ev_fd.dbc (default: classical CAN, or $HIL_CAN_FD=1)")
    if secoc:
        p.add_argument("--secoc-key", metavar="FILE", default=None,
                       help="the authenticated profile (SecOC-style CMAC on CAN FD, dbc/hil_ev_fd_secoc.dbc) with "
                            "the 128-bit AES key in FILE (32 hex digits); both daemons need the same key")


def add_plugin_arg(p: argparse.ArgumentParser) -> None:
    """``--plugin MODULE`` (repeatable): imported before the arguments are read (see :mod:`hil.plugins`)."""
    p.add_argument("--plugin", action="append", default=argparse.SUPPRESS, metavar="MODULE",
                   help="import MODULE (dotted name or .py path) first, e.g. to register a controller; "
                        "repeatable; also HIL_PLUGINS=MODULE[,MODULE]")


def add_controller_args(p: argparse.ArgumentParser, *, default: str | None = "smc-smdo") -> None:
    from hil.control import controller_names

    p.add_argument("--controller", "-c", default=default, metavar="NAME",
                   help=f"speed controller: {', '.join(controller_names())} (default: {default})")
    p.add_argument("--gains", default=None, metavar="SET",
                   help="gain set from config/controllers.yaml (default: the file's default, 'fair')")
    p.add_argument("--gains-file", default=None, metavar="FILE", help="gain sets YAML (default: config/controllers.yaml)")
    add_plugin_arg(p)


def format_metrics(metrics: dict[str, float | None]) -> str:
    width = max(len(k) for k in metrics)
    lines = []
    for key, val in metrics.items():
        shown = "n/a (not exercised)" if val is None else f"{val:.4g}"
        lines.append(f"  {key:<{width}}  {shown}")
    return "\n".join(lines)


def daemon_main(body: Callable[[argparse.Namespace], int],
                parser: argparse.ArgumentParser | Callable[[], argparse.ArgumentParser],
                argv: Sequence[str] | None) -> int:
    """:func:`run_main` for a daemon process: it ends when its parent dies (PR_SET_PDEATHSIG), and a stop
    signal during start-up waits until its outputs are open (then the daemon stops and closes them)."""
    from hil.app.lifecycle import defer_stop_signals, end_with_parent, release_stop_signals

    if argv is not None:  # called in-process (tests): leave the caller's signals alone
        return run_main(body, parser, argv)
    end_with_parent()
    defer_stop_signals()
    try:
        return run_main(body, parser, argv)
    finally:
        release_stop_signals()


def run_daemon(daemon: Any, prog: str) -> int:
    """Run a daemon; each output it could not write is one line on stderr (exit code 2)."""
    rc = daemon.run()
    for err in daemon.output_errors:
        print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
    return rc

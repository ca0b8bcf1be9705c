"""Processes that end cleanly: stop signals as data, children that die with their parent, logs cut whole.

- :class:`StopSignals`: while active, SIGINT/SIGTERM only note themselves (``received``) so that a supervisor
  loop can stop its children and still write every output; :meth:`StopSignals.hold` then ignores further ones
  until the outputs are written. Exit code on a stop: ``128 + signal number`` (130 SIGINT, 143 SIGTERM).
- :func:`end_with_parent`: Linux ``PR_SET_PDEATHSIG`` (through ctypes ``prctl``): when the parent dies, this
  process gets SIGTERM (its own stop handler then writes its outputs). Also exits at once if the parent named
  in ``HIL_PARENT_PID`` is already gone (the race between fork and prctl).
- :func:`keep_whole_lines`: a text log whose writer was killed mid-line loses that last partial line.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
from pathlib import Path
from collections.abc import Iterator
from types import FrameType
from typing import Any

PARENT_ENV = "HIL_PARENT_PID"
_PR_SET_PDEATHSIG = 1
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: note SIGINT/SIGTERM instead of dying; restore the previous handlers on exit."""

    def __init__(self) -> None:
        self.received: signal.Signals | None = None
        self._previous: dict[int, Any] = {}
        self._depth = 0  # re-entrant: a CLI installs it first thing, the runner enters it again

    def _note(self, signum: int, _frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signal.Signals(signum)

    def __enter__(self) -> StopSignals:
        self._depth += 1
        if self._depth == 1:
            for sig in _STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._note)
        return self

    def hold(self) -> None:
        """From here on further stop signals are ignored (outputs are being written)."""
        for sig in _STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def __exit__(self, *_exc: object) -> None:
        self._depth -= 1
        if self._depth == 0:
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)

    @property
    def name(self) -> str | None:
        return self.received.name if self.received is not None else None

    @property
    def exit_code(self) -> int | None:
        return 128 + int(self.received) if self.received is not None else None


def end_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies. False where not supported."""
    expected = os.environ.get(PARENT_ENV)
    if expected and expected.isdigit() and os.getppid() != int(expected):
        print(f"{Path(sys.argv[0]).name}: parent process {expected} is gone; not starting", file=sys.stderr)
        sys.exit(143)
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if ok and expected and expected.isdigit() and os.getppid() != int(expected):
        os.kill(os.getpid(), sig)  # the parent died between the check and prctl
    return ok


def child_env() -> dict[str, str]:
    """The environment for a child that must end with this process (see :func:`end_with_parent`)."""
    return {**os.environ, PARENT_ENV: str(os.getpid())}


def keep_whole_lines(path: Path) -> bool:
    """Cut a text file back to its last newline if its writer died mid-line; True if something was cut."""
    try:
        with open(path, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return False
            back = min(size, 1 << 16)
            f.seek(size - back)
            tail = f.read(back)
            if tail.endswith(b"\n"):
                return False
            cut = tail.rfind(b"\n")
            f.truncate(size - back + cut + 1 if cut >= 0 else 0)
            return True
    except OSError:
        return False


def defer_stop_signals() -> None:
    """Hold SIGINT/SIGTERM pending during a daemon's start-up (imports, bus, outputs), so that a stop that
    early still ends in the daemon's own stop path with every output closed, instead of the default death.

    multiprocessing's resource tracker (shared memory of the recorder) unblocks both signals when it starts,
    so it is started here first, with the signals noted meanwhile and made pending again afterwards."""
    from multiprocessing import resource_tracker

    noted: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _f: noted.append(signum)) for sig in _STOP_SIGNALS}
    try:
        resource_tracker.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for signum in dict.fromkeys(noted):
        os.kill(os.getpid(), signum)  # pending (blocked) again: handled once the outputs are open


def release_stop_signals() -> None:
    """End :func:`defer_stop_signals`: a stop signal that arrived meanwhile is handled now."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


@contextlib.contextmanager
def deferred_stop_signals() -> Iterator[None]:
    """Stop signals pending inside the block (and in children started there: the mask is inherited)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)

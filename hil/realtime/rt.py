"""Real-time set-up for a daemon: each step applied where permitted, and a report of what it got.

:func:`apply_rt` runs these steps in this order, each on its own; a refused step (EPERM, missing device, no
such CPU, ...) is recorded in the :class:`RtReport` and never raises:

1. ``cpu``: pin this process to one CPU (``sched_setaffinity``);
2. ``fifo_priority``: ``SCHED_FIFO`` at that priority (``sched_setscheduler``);
3. ``mlock``: ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``: every page is locked once resident, now
   and later, and is never paged out; memory not yet touched is not faulted in. Without ``MCL_ONFAULT`` the
   call faults in every mapping, reserved or not: measured here on a process with numpy, scipy, cantools,
   python-can, two threads and four ``LatencyStats``, RSS went 111 -> 299 MB and the call took 110–780 ms
   (11 ms with it). The price is a minor fault on the first touch of a page, e.g. every 512 samples of a
   stats buffer. Where ``MCL_ONFAULT`` is unknown (Linux < 4.4) it falls back to ``MCL_CURRENT | MCL_FUTURE``;
4. ``timer_slack_ns``: ``prctl(PR_SET_TIMERSLACK)`` (the default 50 µs slack adds ~50 µs to every sleep);
5. ``dma_latency``: hold ``/dev/cpu_dma_latency`` open at 0 (no deep C-states while the file is open);
6. ``gc_mode``: ``gc.freeze()`` (start-up objects leave the collector's view) or ``gc.disable()``;
7. ``keep_awake="idle-spinner"``: a child ``python -c`` busy loop at ``SCHED_IDLE`` on the same CPU, so the
   vCPU never halts between cycles (waking a halted vCPU is the main latency source on a VM). It only runs
   when nothing else on that CPU wants to, costs the loop nothing, and is killed with its parent by
   ``PR_SET_PDEATHSIG`` (it also polls ``getppid``). ``PR_SET_PDEATHSIG`` fires when the *thread* that started
   it exits: call :func:`apply_rt` from the daemon's main thread.

The default ``keep_awake`` is ``"idle-spinner"``, from ``tools/bench_clock.py`` (figures in its docstring):
with FIFO on a pinned CPU at 1 kHz, the spinner cut the wake-lateness p99 about 3x on a quiet VM (as did
``dma_latency``) and about 40x on a loaded one (where ``dma_latency`` did not help). Both daemons call this
with the same ``cpu``; each starts its own spinner, and two ``SCHED_IDLE`` spinners on one CPU cost no more
than one.

:meth:`RtReport.release` (or leaving ``with apply_rt(...) as rt:``) stops the spinner, closes the dma fd and
undoes the gc change; scheduling, affinity and memory locks stay as they are.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import gc
import os
import signal
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

PR_SET_PDEATHSIG = 1
PR_SET_TIMERSLACK = 29
MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4
DMA_LATENCY_PATH = "/dev/cpu_dma_latency"

# The spinner: die with the parent (prctl, then a getppid poll as a fallback), confirm the parent did not exit
# before prctl took effect, stay SCHED_IDLE on the CPU, spin.
_SPINNER_CODE = """\
import ctypes, os, signal, sys
parent, cpu = int(sys.argv[1]), int(sys.argv[2])
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)
except Exception:
    pass
if os.getppid() != parent:
    sys.exit(0)
try:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
except OSError:
    pass
if cpu >= 0:
    os.sched_setaffinity(0, {cpu})
n = 0
while True:
    n += 1
    if n == 2000000:
        n = 0
        if os.getppid() != parent:
            sys.exit(0)
"""

Status = Literal["ok", "refused", "off"]


@dataclass(frozen=True)
class RtOptions:
    """What to ask for. ``None``/``False``/``"none"``/``"default"`` means: leave that part alone."""

    fifo_priority: int | None = 50
    cpu: int | None = 1
    mlock: bool = True
    dma_latency: bool = False
    gc_mode: Literal["freeze", "disable", "default"] = "freeze"
    keep_awake: Literal["none", "idle-spinner"] = "idle-spinner"
    timer_slack_ns: int | None = 1


@dataclass(frozen=True)
class RtItem:
    """One step: ``name`` (e.g. ``"sched"``), ``status`` and ``text`` as it appears in the summary."""

    name: str
    status: Status
    text: str

    @property
    def got(self) -> bool:
        """True when the step was asked for and applied."""
        return self.status == "ok"


@dataclass
class RtReport(contextlib.AbstractContextManager):
    """What :func:`apply_rt` got, step by step, plus what it holds until :meth:`release`.

    ``spinner_pid``: the keep-awake child; ``dma_fd``: the open ``/dev/cpu_dma_latency``; ``gc_applied``: the gc
    change to undo.
    """

    items: tuple[RtItem, ...]
    spinner_pid: int | None = None
    dma_fd: int | None = None
    gc_applied: Literal["freeze", "disable", "default"] = "default"
    released: bool = field(default=False, init=False)

    def item(self, name: str) -> RtItem:
        """The step called ``name`` (``sched``, ``cpu``, ``mlock``, ``timer_slack``, ``dma_latency``, ``gc``,
        ``keep_awake``)."""
        for it in self.items:
            if it.name == name:
                return it
        raise KeyError(name)

    @property
    def refused(self) -> tuple[RtItem, ...]:
        """The steps that were asked for and not granted."""
        return tuple(it for it in self.items if it.status == "refused")

    def summary(self) -> str:
        """One line: ``rt: SCHED_FIFO 50 ok, cpu1 ok, mlockall ok, ..., keep-awake idle-spinner pid 9``."""
        return "rt: " + ", ".join(it.text for it in self.items)

    def release(self) -> None:
        """Stop the spinner, close the dma fd, undo the gc change. Idempotent; never raises."""
        if self.released:
            return
        self.released = True
        if self.spinner_pid is not None:
            _stop_process(self.spinner_pid)
        if self.dma_fd is not None:
            try:
                os.close(self.dma_fd)
            except OSError:
                pass
        if self.gc_applied == "freeze":
            gc.unfreeze()
        elif self.gc_applied == "disable":
            gc.enable()

    def __exit__(self, *exc_info: object) -> None:  # __enter__ (returns self): AbstractContextManager
        self.release()


def _reason(err: BaseException) -> str:
    """Short reason for a refused step: the errno name (EPERM, ENOENT, ...) or the exception text."""
    if isinstance(err, OSError) and err.errno is not None:
        return errno.errorcode.get(err.errno, str(err.errno))
    return f"{type(err).__name__}: {err}"


@functools.cache
def _libc() -> ctypes.CDLL:
    """The C library already loaded in this process (no ``find_library``: it runs ldconfig)."""
    return ctypes.CDLL(None, use_errno=True)


def _libc_call(name: str, *args: int) -> None:
    """Call a libc function that returns 0 or -1 and errno; raise OSError on failure."""
    fn = getattr(_libc(), name)
    if fn(*[ctypes.c_ulong(a) for a in args]) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def _mlockall() -> None:
    """Lock every page once resident, now and later (see the module docstring)."""
    try:
        _libc_call("mlockall", MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)
    except OSError as err:
        if err.errno != errno.EINVAL:
            raise
        _libc_call("mlockall", MCL_CURRENT | MCL_FUTURE)


def _stop_process(pid: int) -> None:
    """SIGKILL ``pid`` and reap it; a process already gone is fine."""
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


def _step(name: str, label: str, fn: Callable[[], object]) -> RtItem:
    """Run ``fn()``; ``"<label> ok"``, or a ``refused`` item naming the reason if it raised."""
    try:
        fn()
    except (OSError, ValueError, AttributeError) as err:
        return RtItem(name, "refused", f"{label} refused ({_reason(err)})")
    return RtItem(name, "ok", f"{label} ok")


def _spawn_spinner(cpu: int | None) -> int:
    """Start the SCHED_IDLE spinner (already SCHED_IDLE at exec, so it never competes at FIFO); its pid."""
    where = str(-1 if cpu is None else cpu)
    argv = [sys.executable, "-I", "-S", "-c", _SPINNER_CODE, str(os.getpid()), where]
    try:
        return os.posix_spawn(
            sys.executable, argv, os.environ, scheduler=(os.SCHED_IDLE, os.sched_param(0))
        )
    except OSError:  # the spawn attribute is refused: start normally, the child sets SCHED_IDLE itself
        return os.posix_spawn(sys.executable, argv, os.environ)


def apply_rt(opts: RtOptions = RtOptions()) -> RtReport:
    """Apply ``opts`` step by step (see the module docstring) and report; never raises for a refused step."""
    items: list[RtItem] = []
    spinner_pid: int | None = None
    dma_fd: int | None = None
    gc_applied: Literal["freeze", "disable", "default"] = "default"

    # Pin first, so the FIFO task and the spinner start on their CPU; report sched before cpu.
    if opts.cpu is None:
        cpu_item = RtItem("cpu", "off", "cpu unpinned")
    else:
        cpu = opts.cpu
        cpu_item = _step("cpu", f"cpu{cpu}", lambda: os.sched_setaffinity(0, {cpu}))
    if opts.fifo_priority is None:
        items.append(RtItem("sched", "off", "sched default"))
    else:
        prio = opts.fifo_priority
        items.append(
            _step(
                "sched",
                f"SCHED_FIFO {prio}",
                lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio)),
            )
        )
    items.append(cpu_item)

    if opts.mlock:
        items.append(_step("mlock", "mlockall", _mlockall))
    else:
        items.append(RtItem("mlock", "off", "mlockall off"))

    if opts.timer_slack_ns is None:
        items.append(RtItem("timer_slack", "off", "timer slack default"))
    else:
        ns = opts.timer_slack_ns
        items.append(
            _step("timer_slack", f"slack {ns}ns", lambda: _libc_call("prctl", PR_SET_TIMERSLACK, ns, 0, 0, 0))
        )

    if opts.dma_latency:
        try:
            fd = os.open(DMA_LATENCY_PATH, os.O_WRONLY | os.O_CLOEXEC)
            try:
                os.write(fd, struct.pack("i", 0))
            except OSError:
                os.close(fd)
                raise
            dma_fd = fd
            items.append(RtItem("dma_latency", "ok", "dma_latency 0 ok"))
        except OSError as err:
            items.append(RtItem("dma_latency", "refused", f"dma_latency refused ({_reason(err)})"))
    else:
        items.append(RtItem("dma_latency", "off", "dma_latency off"))

    if opts.gc_mode == "freeze":
        gc.freeze()
        gc_applied = "freeze"
        items.append(RtItem("gc", "ok", "gc frozen"))
    elif opts.gc_mode == "disable":
        was_enabled = gc.isenabled()
        gc.disable()
        gc_applied = "disable" if was_enabled else "default"
        items.append(RtItem("gc", "ok", "gc disabled"))
    else:
        items.append(RtItem("gc", "off", "gc default"))

    if opts.keep_awake == "idle-spinner":
        spin_cpu = opts.cpu if cpu_item.got else None  # pinning was refused: the spinner could not pin either
        try:
            spinner_pid = _spawn_spinner(spin_cpu)
            where = "" if spin_cpu is not None else " (unpinned)"
            items.append(RtItem("keep_awake", "ok", f"keep-awake idle-spinner pid {spinner_pid}{where}"))
        except OSError as err:
            items.append(RtItem("keep_awake", "refused", f"keep-awake idle-spinner refused ({_reason(err)})"))
    else:
        items.append(RtItem("keep_awake", "off", "keep-awake none"))

    return RtReport(tuple(items), spinner_pid=spinner_pid, dma_fd=dma_fd, gc_applied=gc_applied)


def demote_current_thread() -> None:
    """Background work must never compete with a real-time loop: drop an inherited SCHED_FIFO/RR to
    SCHED_OTHER (Linux: the calling thread only)."""
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass

"""Rerun recording from a separate process, so that the SDK's work never holds a control loop's GIL.

Measured on this VM (README, "Recording cost"): with :class:`hil.record.telemetry.Recorder` inside the plant
daemon the loop's compute p99 rose from ~180 µs to ~420-620 µs and the round-trip p99 from ~450 µs to
1.1-1.7 ms, because the SDK's background conversion holds the GIL. Here the loop only copies one row into a
shared-memory ring (~1 µs); a child process (plain SCHED_OTHER, not pinned to the real-time CPU) drains the
ring every 0.1 s into a :class:`~hil.record.telemetry.Recorder`.

Same API as the in-process recorder: ``log(t_s, values)``, ``event(t_s, text)``, ``close()``. ``close()`` (on a
clean stop or a SIGTERM) lets the child drain every row and write the file footer. If the parent dies, the
child notices, drains and closes the file too. Rows are never blocked on; if the child falls more than
``capacity`` rows behind, the oldest rows are lost and counted in ``overruns``.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import RecordingError
from hil.record.outputs import remove_partial

DRAIN_PERIOD_S = 0.1
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_HDR = 4  # int64 header: write count, closed flag, child ready, child done


class RecorderProcess:
    def __init__(self, *, signals: Sequence[str], recording_id: str, rrd_path: Path | None = None,
                 connect: str | None = None, blueprint: bool = True, capacity: int = 1 << 16,
                 decimation: dict[str, int] | None = None) -> None:
        from hil.record.layout import SIGNALS

        unknown = [s for s in signals if s not in SIGNALS]
        if unknown:
            raise ValueError(f"unknown signal(s) {unknown}")
        self.signals = tuple(signals)
        self.width = len(self.signals) + 1
        self.capacity = capacity
        self._rrd_path = Path(rrd_path) if rrd_path is not None else None
        # stop signals held while the child and its shared memory come to be: a stop now would orphan them.
        # (This also undoes multiprocessing's resource tracker, which unblocks SIGINT/SIGTERM when it starts,
        # so a daemon that defers stop signals during start-up keeps deferring them.)
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            self._start_child(recording_id, rrd_path, connect, blueprint, decimation)
        except BaseException:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
            raise
        try:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
            self._wait_started(rrd_path)
        except BaseException:  # a stop signal during start-up: the child still closes its file, never hangs
            self.close(raise_errors=False)
            raise

    def _start_child(self, recording_id: str, rrd_path: Path | None, connect: str | None, blueprint: bool,
                     decimation: dict[str, int] | None) -> None:
        capacity = self.capacity
        self._shm = shared_memory.SharedMemory(create=True, size=8 * (_HDR + capacity * self.width))
        self._hdr = np.ndarray((_HDR,), dtype=np.int64, buffer=self._shm.buf)
        self._hdr[:] = 0
        self._ring = np.ndarray((capacity, self.width), dtype=np.float64, buffer=self._shm.buf, offset=8 * _HDR)
        self._n = 0
        ctx = mp.get_context("spawn")
        self._events: Any = ctx.Queue()
        self._outcome, child_end = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_child_main, name="hil-recorder", daemon=False, args=(
            self._shm.name, self.signals, capacity, recording_id, str(rrd_path) if rrd_path else None,
            connect, blueprint, self._events, os.getpid(), decimation, child_end))
        self._closed = False
        self._proc.start()
        child_end.close()
        _LIVE.add(self)
        _register_atexit()

    def _wait_started(self, rrd_path: Path | None) -> None:
        deadline = time.monotonic() + 60.0
        while self._hdr[2] == 0:
            if not self._proc.is_alive():
                said = self._outcome.recv() if self._outcome.poll(1.0) else None
                raise RecordingError(said or f"{rrd_path}: the recorder process failed to start "
                                            f"(exit code {self._proc.exitcode})")
            if time.monotonic() > deadline:
                raise RecordingError(f"{rrd_path or 'viewer stream'}: the recorder process did not start "
                                     "within 60 s")
            time.sleep(0.01)

    def log(self, t_s: float, values: Sequence[float]) -> None:
        """Copy one row into the ring (never blocks)."""
        row = self._ring[self._n % self.capacity]
        row[0] = t_s
        row[1:] = values
        self._n += 1
        self._hdr[0] = self._n

    def event(self, t_s: float, text: str, level: str = "WARN") -> None:
        self._events.put((t_s, text, level))

    def close(self, timeout_s: float = 60.0, *, raise_errors: bool = True) -> None:
        """Let the child drain every row, close the file (footer) and check it. Raises RecordingError if the
        file could not be completed (it is then removed: never left corrupt), unless ``raise_errors`` is off."""
        if self._closed:
            return
        self._closed = True
        _LIVE.discard(self)
        self._hdr[1] = 1
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.kill()  # the child ignores SIGTERM by design
            self._proc.join(5)
        try:
            problem = self._outcome.recv() if self._outcome.poll() else None
        except (EOFError, OSError):  # the child ended without a word (killed)
            problem = None
        if problem is None and self._proc.exitcode != 0:
            problem = f"the recorder process ended with exit code {self._proc.exitcode}"
            if self._rrd_path is not None and remove_partial(self._rrd_path):  # killed mid-write: never corrupt
                problem = f"{self._rrd_path}: {problem}; the partial file was removed"
        self._outcome.close()
        self._events.close()
        del self._hdr, self._ring
        self._shm.close()
        self._shm.unlink()
        if problem and raise_errors:
            raise RecordingError(problem)

    def __enter__(self) -> RecorderProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


_LIVE: set[RecorderProcess] = set()
_ATEXIT: list[bool] = []


def _register_atexit() -> None:
    """Close recorders the program forgot (e.g. a stop signal between start and assignment) at exit. Registered
    after multiprocessing's own exit hook, so it runs before that one joins the (still running) child."""
    if not _ATEXIT:
        _ATEXIT.append(True)
        atexit.register(_close_forgotten)


def _close_forgotten() -> None:
    for rec in list(_LIVE):
        rec.close(timeout_s=20.0, raise_errors=False)


def _child_main(shm_name: str, signals: tuple[str, ...], capacity: int, recording_id: str,
                rrd_path: str | None, connect: str | None, blueprint: bool, events: Any,
                parent_pid: int, decimation: dict[str, int] | None = None, outcome: Any = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when we stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from hil.record.telemetry import Recorder

    shm = shared_memory.SharedMemory(name=shm_name)
    width = len(signals) + 1
    hdr = np.ndarray((_HDR,), dtype=np.int64, buffer=shm.buf)
    ring = np.ndarray((capacity, width), dtype=np.float64, buffer=shm.buf, offset=8 * _HDR)
    try:
        rec = Recorder(signals=signals, recording_id=recording_id, rrd_path=Path(rrd_path) if rrd_path else None,
                       connect=connect, blueprint=blueprint, decimation=decimation)
    except RecordingError as exc:  # e.g. a full disk: said to the parent, no traceback
        if rrd_path is not None:
            remove_partial(Path(rrd_path))
        if outcome is not None:
            outcome.send(str(exc))
            outcome.close()
        del hdr, ring
        shm.close()
        os._exit(3)  # rerun's threads may still wait on the sink: do not join them at exit
    hdr[2] = 1
    done = 0
    try:
        while True:
            closing = hdr[1] != 0 or os.getppid() != parent_pid
            n = int(hdr[0])
            if n - done > capacity:  # overrun: the oldest rows were overwritten
                done = n - capacity
            while done < n:
                row = ring[done % capacity]
                rec.log(float(row[0]), row[1:].tolist())
                done += 1
            while not events.empty():
                try:
                    t, text, level = events.get_nowait()
                except Exception:  # noqa: BLE001 - queue emptied or parent gone
                    break
                rec.event(t, text, level)
            if closing:
                break
            time.sleep(DRAIN_PERIOD_S)
    finally:
        rec.close()
        problem = _check_file(rec, rrd_path)
        if outcome is not None:
            outcome.send(problem)
            outcome.close()
        hdr[3] = 1
        del hdr, ring
        shm.close()


def _check_file(rec: Any, rrd_path: str | None) -> str | None:
    """After closing: None if the .rrd is whole (``rerun rrd verify``), else why; a broken file is removed.
    The SDK's file sink does not report a full disk itself, so the file is checked, not the sink."""
    if rrd_path is None:
        return str(rec.error) if rec.error else None
    from hil.record.telemetry import verify_recording

    ok, why = verify_recording(Path(rrd_path))
    if ok and rec.error is None:
        return None
    removed = remove_partial(Path(rrd_path))
    reason = str(rec.error) if rec.error else "not a whole recording (rerun rrd verify failed)"
    if os.path.isdir(os.path.dirname(rrd_path) or "."):
        try:
            st = os.statvfs(os.path.dirname(rrd_path) or ".")
            if st.f_bavail == 0:
                reason = "no space left on the device"
        except OSError:
            pass
    return f"{rrd_path}: {reason}" + ("; the partial file was removed" if removed else "")

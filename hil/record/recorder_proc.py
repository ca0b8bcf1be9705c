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

DRAIN_PERIOD_S = 0.1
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
        nbytes = 8 * (_HDR + capacity * self.width)
        self._shm = shared_memory.SharedMemory(create=True, size=nbytes)
        self._hdr = np.ndarray((_HDR,), dtype=np.int64, buffer=self._shm.buf)
        self._hdr[:] = 0
        self._ring = np.ndarray((capacity, self.width), dtype=np.float64, buffer=self._shm.buf, offset=8 * _HDR)
        self._n = 0
        ctx = mp.get_context("spawn")
        self._events: Any = ctx.Queue()
        self._proc = ctx.Process(target=_child_main, name="hil-recorder", daemon=False, args=(
            self._shm.name, self.signals, capacity, recording_id, str(rrd_path) if rrd_path else None,
            connect, blueprint, self._events, os.getpid(), decimation))
        self._proc.start()
        self._closed = False
        deadline = time.monotonic() + 60.0
        while self._hdr[2] == 0:
            if not self._proc.is_alive():
                raise RecordingError(f"{rrd_path}: the recorder process failed to start "
                                     f"(exit code {self._proc.exitcode})")
            if time.monotonic() > deadline:
                raise RecordingError("the recorder process did not start within 60 s")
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

    def close(self, timeout_s: float = 60.0) -> None:
        if self._closed:
            return
        self._closed = True
        self._hdr[1] = 1
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5)
        self._events.close()
        del self._hdr, self._ring
        self._shm.close()
        self._shm.unlink()

    def __enter__(self) -> RecorderProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _child_main(shm_name: str, signals: tuple[str, ...], capacity: int, recording_id: str,
                rrd_path: str | None, connect: str | None, blueprint: bool, events: Any,
                parent_pid: int, decimation: dict[str, int] | None = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when we stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from hil.record.telemetry import Recorder

    shm = shared_memory.SharedMemory(name=shm_name)
    width = len(signals) + 1
    hdr = np.ndarray((_HDR,), dtype=np.int64, buffer=shm.buf)
    ring = np.ndarray((capacity, width), dtype=np.float64, buffer=shm.buf, offset=8 * _HDR)
    rec = Recorder(signals=signals, recording_id=recording_id, rrd_path=Path(rrd_path) if rrd_path else None,
                   connect=connect, blueprint=blueprint, decimation=decimation)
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
        hdr[3] = 1
        del hdr, ring
        shm.close()

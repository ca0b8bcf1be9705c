"""The CAN log writer: :class:`CanLogWriter` (see the package docstring, "Writing")."""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import IO

import can

from hil.errors import LogError
from hil.realtime.rt import demote_current_thread
from hil.record.canlog.formats import _BINARY, _have_asammdf, _mf4_missing, _suffix


def _open_file(path: Path, binary: bool) -> IO:
    """How :class:`CanLogWriter` opens its output (a seam for tests that simulate a full disk)."""
    if binary:
        return open(path, "wb")  # noqa: SIM115 - owned by the python-can writer
    return open(path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115


class CanLogWriter(can.Listener):
    """Log CAN frames to ``path``; the format follows the suffix (see the module docstring).

    Usable as a :class:`can.Listener` (``on_message_received`` is :meth:`write`) and as a context manager.
    Raises LogError at construction for an unknown suffix, a missing ``asammdf`` (``.mf4``) or a file that
    cannot be created. Attributes: ``path``, ``channel``, ``error`` (None or LogError), ``frames_written``
    (frames safely in the file), ``frames_dropped``.
    """

    FLUSH_PERIOD_S = 0.2
    MAX_QUEUE = 500_000  # frames (~100 MB); beyond this, frames are dropped and counted
    _YIELD_EVERY = 32  # frames per GIL-holding step of the writer thread (~100 µs)

    def __init__(self, path: Path | str, channel: str = "vcan0", *, flush_period_s: float | None = None) -> None:
        self.path = Path(path)
        self.channel = channel
        self.error: LogError | None = None
        self.frames_written = 0
        self._dropped_hot = 0  # counted by write() (caller's thread)
        self._dropped_io = 0  # counted by the I/O path
        self._closed = True
        self._suffix = _suffix(self.path)
        if self._suffix == ".mf4" and not _have_asammdf():
            raise _mf4_missing(self.path)
        self.flush_period_s = float(flush_period_s if flush_period_s is not None else self.FLUSH_PERIOD_S)
        if not self.flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        try:
            self._file = _open_file(self.path, self._suffix in _BINARY)
        except OSError as e:
            raise LogError(f"{self.path}: cannot create CAN log: {e.strerror or e}") from e
        try:
            self._writer = self._make_writer()
        except OSError as e:
            self._file.close()
            raise LogError(f"{self.path}: cannot write CAN log: {e.strerror or e}") from e
        self._queue: deque = deque()
        self._io_lock = threading.RLock()
        self._io_owner: int | None = None
        self._close_pending = False
        self._failed = False
        self._pending_frames = 0  # frames handed to the python-can writer since the last good flush
        self._good_size = 0
        self._blf_stats: tuple | None = None
        self._stop = threading.Event()
        self._closed = False
        try:
            self._sync()  # header (ASC, BLF, CSV) durable; sets the first good size
        except Exception as e:  # noqa: BLE001
            self._fail(e)
        self._thread = threading.Thread(target=self._run, name=f"hil-canlog-{self.path.name}", daemon=True)
        self._thread.start()

    def _make_writer(self) -> can.io.generic.MessageWriter:
        f = self._file
        if self._suffix == ".log":
            return can.CanutilsLogWriter(f, channel=self.channel)
        if self._suffix == ".asc":
            return can.ASCWriter(f, channel=1)
        if self._suffix == ".blf":
            return can.BLFWriter(f, channel=1)
        if self._suffix == ".csv":
            return can.CSVWriter(f)
        return can.MF4Writer(f)  # pragma: no cover - needs asammdf

    # ------------------------------------------------------------------------------------------ hot path
    def write(self, msg: can.Message) -> None:
        """Queue one frame (a snapshot: the caller may reuse ``msg``). Never blocks, never raises on I/O."""
        if self._closed or self._failed:
            self._dropped_hot += 1
            return
        q = self._queue
        if len(q) >= self.MAX_QUEUE:
            self._dropped_hot += 1
            return
        q.append(
            (
                msg.timestamp or time.time(),
                msg.arbitration_id,
                msg.is_extended_id,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.is_fd,
                msg.bitrate_switch,
                msg.error_state_indicator,
                msg.dlc,
                bytes(msg.data) if msg.data is not None else b"",
                msg.is_rx,
            )
        )

    on_message_received = write

    @property
    def frames_dropped(self) -> int:
        """Frames not in the file: written after close() or a failure, over the queue limit, or lost in the failure."""
        return self._dropped_hot + self._dropped_io

    # ------------------------------------------------------------------------------------------ background
    def _run(self) -> None:
        demote_current_thread()
        while not self._stop.wait(self.flush_period_s):
            self._drain(yield_gil=True)

    def _drain(self, *, yield_gil: bool) -> None:
        with self._io_lock:
            outer = self._io_owner
            self._io_owner = threading.get_ident()
            try:
                self._write_queued(yield_gil)
            finally:
                self._io_owner = outer
        if self._close_pending and outer is None:
            self._close_pending = False
            self.close()

    def _write_queued(self, yield_gil: bool) -> None:
        """Hand the queued frames to the python-can writer and sync; a failure stops logging (lock held)."""
        if self._failed:
            return
        try:
            q = self._queue
            w = self._writer
            ch = self.channel
            k = 0
            while q:
                ts, aid, ext, rtr, err, fd, brs, esi, dlc, data, rx = q.popleft()
                self._pending_frames += 1  # counted before writing: a frame the write fails on is lost too
                w.on_message_received(
                    can.Message(
                        timestamp=ts,
                        arbitration_id=aid,
                        is_extended_id=ext,
                        is_remote_frame=rtr,
                        is_error_frame=err,
                        is_fd=fd,
                        bitrate_switch=brs,
                        error_state_indicator=esi,
                        dlc=dlc,
                        data=data,
                        is_rx=rx,
                        channel=ch,
                        check=False,
                    )
                )
                k += 1
                if yield_gil and k % self._YIELD_EVERY == 0:
                    time.sleep(1e-4)  # a real pause, so a waiting control loop gets the GIL (sleep(0) may not)
            self._sync()
        except Exception as e:  # noqa: BLE001 - never into the control loop
            self._fail(e)

    def _sync(self) -> None:
        """Push everything handed to the python-can writer into the file; remember the good size."""
        w = self._writer
        if isinstance(w, can.BLFWriter):
            while w._buffer_size > 0 and not w.file.closed:  # noqa: SLF001 - close the open container
                w._flush()  # noqa: SLF001
        self._file.flush()
        self._good_size = os.stat(self.path).st_size
        self.frames_written += self._pending_frames
        self._pending_frames = 0
        if isinstance(w, can.BLFWriter):
            self._blf_stats = (w.object_count, w.uncompressed_size, w.start_timestamp, w.stop_timestamp)

    def _fail(self, exc: BaseException) -> None:
        """Stop logging after a write error and leave the file as it was after the last good flush."""
        if self._failed:
            return
        self._failed = True
        lost = len(self._queue) + self._pending_frames
        self._queue.clear()
        self._dropped_io += lost
        why = f"[Errno {exc.errno}] {exc.strerror}" if isinstance(exc, OSError) and exc.errno else repr(exc)
        self.error = LogError(
            f"{self.path}: CAN log write failed ({why}); logging stopped, "
            f"{self.frames_written} frames kept, {lost} lost, later frames dropped"
        )
        self._pending_frames = 0
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 - the failed buffer may fail again on close
            pass
        try:
            if os.stat(self.path).st_size > self._good_size:
                os.truncate(self.path, self._good_size)
        except OSError:
            pass
        self._repair_trailer()

    def _repair_trailer(self) -> None:
        """Best effort: the format's closing record for a file cut at the last good flush."""
        w = self._writer
        try:
            if isinstance(w, can.BLFWriter) and self._blf_stats is not None:
                (w.object_count, w.uncompressed_size, w.start_timestamp, w.stop_timestamp) = self._blf_stats
                with open(self.path, "r+b") as f:
                    w.file = f
                    w._write_header(self._good_size)  # noqa: SLF001 - header with the kept counts
            elif isinstance(w, can.ASCWriter) and w.header_written:
                with open(self.path, "a", encoding="utf-8", newline="\n") as f:
                    f.write("End TriggerBlock\n")
        except Exception:  # noqa: BLE001 - readers do not need the trailer
            pass

    # ------------------------------------------------------------------------------------------ control
    def flush(self) -> None:
        """Write every queued frame to the file now (ms: not for the hot path). Never raises on I/O."""
        if self._closed:
            return
        self._drain(yield_gil=False)

    def close(self) -> None:
        """Write everything queued, finish the file, stop the thread. Idempotent, never raises on I/O.

        Safe from a SIGTERM path: if it interrupts this writer's own I/O on the same thread (a signal handler
        calling close()), the close completes as soon as that I/O returns.
        """
        if self._closed:
            return
        if self._io_owner == threading.get_ident():
            self._close_pending = True
            return
        self._closed = True  # write() drops from here on
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        with self._io_lock:
            self._io_owner = threading.get_ident()
            try:
                self._write_queued(yield_gil=False)
                if not self._failed:
                    try:
                        self._writer.stop()  # ASC trailer, BLF header with counts, close
                        self._good_size = os.stat(self.path).st_size
                    except Exception as e:  # noqa: BLE001
                        self._fail(e)
            finally:
                self._io_owner = None

    def stop(self) -> None:  # can.Listener API
        self.close()

    def __enter__(self) -> CanLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"CanLogWriter({str(self.path)!r}, channel={self.channel!r})"

"""CAN logs: a writer cheap enough for the 1 kHz loop, and a reader with clear errors.

Formats, chosen by suffix (python-can's writers underneath):

======== =========================================== ===================================================
suffix   format                                       timestamps read back
======== =========================================== ===================================================
``.log`` candump ``-L`` (``canplayer``, ``cantools`` absolute, 1 µs (6 decimals)
         ``decode``): ``(1700000000.123456) vcan0
         060#0011223344556677 T``
``.asc`` Vector ASCII                                 absolute; the start of the trigger block is stored
                                                      to 1 ms, offsets to 1 µs: all frames of a file are
                                                      shifted by the same 0..1 ms
``.blf`` Vector binary logging format                 absolute, 1 ns
``.csv`` python-can CSV (no channel, no FD)           absolute, full float
``.mf4`` ASAM MDF4, only if ``asammdf`` is installed  absolute
======== =========================================== ===================================================

Writing
-------
:meth:`CanLogWriter.write` snapshots the frame (id, flags, a copy of the data) into an in-memory queue
(0.3-0.5 µs, see ``tools/bench_telemetry.py``) and returns; it never touches the file. A background thread
(SCHED_OTHER) drains the queue every ``flush_period_s`` (0.2 s) through the python-can writer (3-4 µs of CPU
per frame), pausing 0.1 ms every 32 frames so that a waiting loop gets the GIL, then flushes the file (for BLF
it closes the current container, so that every flush leaves complete, readable containers). A frame with
timestamp 0 or None (a frame built for sending) is stamped with ``time.time()`` in :meth:`write`. Every frame
is written with the writer's ``channel``.

On a write error (disk full, I/O error) the writer stops logging, truncates the file back to the end of the
last complete flush (so every line or container in it is whole), finishes the format's trailer where it can,
and keeps the error in :attr:`CanLogWriter.error` (a :class:`LogError`) for the daemon to report. Nothing is
raised into the caller, neither by :meth:`write` nor by :meth:`close`. Frames not written are counted in
:attr:`CanLogWriter.frames_dropped`.

Reading
-------
:func:`read_log` yields :class:`can.Message` and raises :class:`LogError` naming the file and the line (text
formats) or byte offset (BLF) of the first bad record. ``.log`` and ``.csv`` are parsed here (python-can's
readers cannot tell the line); ``.asc`` goes through python-can with line tracking. A text file whose last line
has no newline was cut off mid-line and is reported as truncated.
"""

from __future__ import annotations

import base64
import binascii
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO

import can

from hil.errors import LogError
from hil.realtime.rt import demote_current_thread

__all__ = ["CanLogWriter", "read_log", "SUPPORTED_SUFFIXES"]

SUPPORTED_SUFFIXES: tuple[str, ...] = (".log", ".asc", ".blf", ".csv", ".mf4")
_BINARY = {".blf", ".mf4"}
_CAN_ERR_FLAG = 0x20000000
_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
_FD_LENGTHS = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64}


def _supported() -> str:
    return ", ".join(SUPPORTED_SUFFIXES)


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in SUPPORTED_SUFFIXES:
        raise LogError(f"{path}: unknown CAN log format {path.suffix or '(no suffix)'!r}; supported: {_supported()}")
    return s


def _have_asammdf() -> bool:
    try:
        import asammdf  # noqa: F401, PLC0415

        return True
    except ImportError:
        return False


def _mf4_missing(path: Path) -> LogError:
    return LogError(
        f"{path}: .mf4 needs the asammdf package (pip install 'python-can[mf4]'), which is not installed; "
        f"use one of .log, .asc, .blf, .csv"
    )



def _open_file(path: Path, binary: bool) -> IO:
    """How :class:`CanLogWriter` opens its output (a seam for tests that simulate a full disk)."""
    if binary:
        return open(path, "wb")  # noqa: SIM115 - owned by the python-can writer
    return open(path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115


# ================================================================================================= writer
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


# ================================================================================================= reader
def read_log(path: Path | str) -> Iterator[can.Message]:
    """Iterate the frames of a CAN log (format by suffix). Raises LogError naming file and line/byte.

    Missing, unreadable or unknown-format files raise here; bad records raise while iterating, after the
    frames before them have been yielded.
    """
    p = Path(path)
    suffix = _suffix(p)
    if not p.exists():
        raise LogError(f"{p}: no such CAN log")
    if p.is_dir():
        raise LogError(f"{p}: is a directory, not a CAN log")
    try:
        with open(p, "rb") as f:
            f.read(1)
    except OSError as e:
        raise LogError(f"{p}: cannot read CAN log: {e.strerror or e}") from e
    if suffix == ".log":
        return _read_candump(p)
    if suffix == ".csv":
        return _read_csv(p)
    if suffix == ".asc":
        return _read_asc(p)
    if suffix == ".blf":
        return _read_blf(p)
    if not _have_asammdf():
        raise _mf4_missing(p)
    return _read_generic(p, can.MF4Reader)  # pragma: no cover - needs asammdf


class _Lines:
    """Text lines with their numbers; a last line without newline raises LogError (the file was cut off)."""

    def __init__(self, path: Path, kind: str) -> None:
        self.path = path
        self.kind = kind
        self.lineno = 0
        self.line = ""
        self._f = open(path, encoding="utf-8", errors="strict", newline="")  # noqa: SIM115
        self.closed = False

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        try:
            line = self._f.readline()
        except UnicodeDecodeError as e:
            raise LogError(f"{self.path}:{self.lineno + 1}: not a text {self.kind} (undecodable byte {e.start})") from e
        if not line:
            raise StopIteration
        self.lineno += 1
        self.line = line
        if not line.endswith("\n"):
            if line.strip():
                raise LogError(
                    f"{self.path}:{self.lineno}: truncated {self.kind} line (file ends mid-line): {line.strip()!r}"
                )
            raise StopIteration
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self._f.close()
        self.closed = True

    def bad(self, what: str, why: str) -> LogError:
        return LogError(f"{self.path}:{self.lineno}: malformed {what} line: {self.line.strip()!r} ({why})")


def _hexbytes(s: str) -> bytes:
    if len(s) % 2:
        raise ValueError("odd number of hex digits")
    return bytes.fromhex(s)


def _parse_candump(line: str) -> can.Message:
    parts = line.split()
    if len(parts) not in (3, 4):
        raise ValueError("expected '(TIME) IFACE ID#DATA [R|T]'")
    ts_s, channel, frame = parts[:3]
    is_rx = True
    if len(parts) == 4:
        if parts[3] not in ("R", "T", "r", "t"):
            raise ValueError(f"direction {parts[3]!r} is not R or T")
        is_rx = parts[3] in ("R", "r")
    if not (ts_s.startswith("(") and ts_s.endswith(")")):
        raise ValueError("timestamp must be '(seconds.micros)'")
    body = ts_s[1:-1]
    sec, dot, frac = body.partition(".")
    if not (sec.isdigit() and dot and frac.isdigit()):
        raise ValueError(f"bad timestamp {ts_s!r}")
    ts = float(body)
    if "#" not in frame:
        raise ValueError("no '#' between id and data")
    id_s, _, data_s = frame.partition("#")
    if len(id_s) not in (3, 8):
        raise ValueError(f"id {id_s!r} must have 3 (standard) or 8 (extended) hex digits")
    can_id = int(id_s, 16)
    ext = len(id_s) == 8
    if not ext and can_id > 0x7FF:
        raise ValueError(f"standard id {id_s} above 0x7FF")
    is_fd = brs = esi = remote = False
    if data_s.startswith("#"):  # CAN FD: ##<flags><data>
        if len(data_s) < 2:
            raise ValueError("CAN FD frame without flags nibble")
        is_fd = True
        flags = int(data_s[1], 16)
        brs, esi = bool(flags & 1), bool(flags & 2)
        data_s = data_s[2:]
    if data_s[:1] in ("R", "r") and not is_fd:
        remote = True
        dlc = int(data_s[1:], 16) if len(data_s) > 1 else 0
        if dlc > 8:
            raise ValueError(f"remote frame length {dlc} > 8")
        data = b""
    else:
        if "_" in data_s and not is_fd:  # classic frame with len8_dlc suffix: data_<dlc>
            data_s, _, dlc_s = data_s.partition("_")
            int(dlc_s, 16)
        data = _hexbytes(data_s)
        dlc = len(data)
        if is_fd:
            if dlc not in _FD_LENGTHS:
                raise ValueError(f"{dlc} bytes is not a CAN FD length")
        elif dlc > 8:
            raise ValueError(f"{dlc} data bytes in a classic frame")
    if ext and can_id & _CAN_ERR_FLAG:
        return can.Message(timestamp=ts, is_error_frame=True, channel=channel, is_rx=is_rx, check=False)
    if ext and can_id > 0x1FFFFFFF:
        raise ValueError(f"extended id {id_s} above 0x1FFFFFFF")
    return can.Message(
        timestamp=ts,
        arbitration_id=can_id,
        is_extended_id=ext,
        is_remote_frame=remote,
        is_fd=is_fd,
        bitrate_switch=brs,
        error_state_indicator=esi,
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=is_rx,
        check=False,
    )


def _read_candump(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "candump")
    try:
        for line in lines:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            try:
                msg = _parse_candump(s)
            except ValueError as e:
                raise lines.bad("candump", str(e)) from None
            yield msg
    finally:
        lines.close()


def _read_csv(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "CSV")
    try:
        first = lines.readline()
        if not first:
            return
        if first.strip() != _CSV_HEADER:
            raise lines.bad("CSV header", f"expected {_CSV_HEADER!r}")
        for line in lines:
            s = line.strip()
            if not s:
                continue
            try:
                fields = s.split(",")
                if len(fields) != 7:
                    raise ValueError(f"{len(fields)} fields, expected 7")
                ts, aid, ext, rtr, err, dlc_s, data_s = fields
                if any(x not in ("0", "1") for x in (ext, rtr, err)):
                    raise ValueError("extended/remote/error must be 0 or 1")
                data = base64.b64decode(data_s, validate=True)
                dlc = int(dlc_s)
                if rtr == "0" and err == "0" and len(data) != dlc:
                    raise ValueError(f"dlc {dlc} but {len(data)} data bytes")
                msg = can.Message(
                    timestamp=float(ts),
                    arbitration_id=int(aid, 16),
                    is_extended_id=ext == "1",
                    is_remote_frame=rtr == "1",
                    is_error_frame=err == "1",
                    dlc=dlc,
                    data=data,
                    check=False,
                )
            except (ValueError, binascii.Error) as e:
                raise lines.bad("CSV", str(e)) from None
            yield msg
    finally:
        lines.close()


def _check_frame(msg: can.Message) -> str | None:
    if msg.is_error_frame or msg.is_remote_frame:
        return None
    n = len(msg.data) if msg.data is not None else 0
    if msg.is_fd:
        return None if n == msg.dlc else f"length {msg.dlc} but {n} data bytes"
    return None if n == min(msg.dlc, 8) else f"dlc {msg.dlc} but {n} data bytes (truncated?)"


def _checked(reader: Iterable[can.Message], bad_data: Callable[[str], LogError],
             bad_frame: Callable[[str], LogError]) -> Iterator[can.Message]:
    """The frames of a python-can reader; whatever it raises, or a frame that fails :func:`_check_frame`,
    becomes the LogError the callbacks build from the reason (they name the file and the place)."""
    it = iter(reader)
    while True:
        try:
            msg = next(it)
        except StopIteration:
            return
        except LogError:
            raise
        except Exception as e:  # noqa: BLE001 - python-can raises ValueError, IndexError, zlib.error...
            raise bad_data(f"{type(e).__name__}: {e}") from None
        why = _check_frame(msg)
        if why:
            raise bad_frame(why)
        yield msg


def _read_asc(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "ASC")
    try:
        reader = can.ASCReader(lines, relative_timestamp=False)
        bad = lambda why: lines.bad("ASC", why)  # noqa: E731
        yield from _checked(reader, bad, bad)
    finally:
        lines.close()


_BLF_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_BLF_OBJ_HEADER = struct.Struct("<4sHHLL")


def _scan_blf(p: Path) -> None:
    """Check the BLF object structure (python-can's reader silently drops a cut-off last container)."""
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(_BLF_FILE_HEADER.size)
        if len(head) < _BLF_FILE_HEADER.size or head[:4] != b"LOGG":
            raise LogError(f"{p}: byte 0: not a BLF file (no LOGG header)")
        off = _BLF_FILE_HEADER.unpack(head)[1]
        while off < size:
            f.seek(off)
            h = f.read(_BLF_OBJ_HEADER.size)
            if len(h) < _BLF_OBJ_HEADER.size:
                raise LogError(f"{p}: byte {off}: truncated BLF object header ({len(h)} of 16 bytes)")
            sig, _hsize, _ver, obj_size, _typ = _BLF_OBJ_HEADER.unpack(h)
            if sig != b"LOBJ":
                raise LogError(f"{p}: byte {off}: malformed BLF object (signature {sig!r}, expected b'LOBJ')")
            if obj_size < _BLF_OBJ_HEADER.size:
                raise LogError(f"{p}: byte {off}: malformed BLF object (size {obj_size})")
            end = off + obj_size
            if end > size:
                raise LogError(f"{p}: byte {off}: truncated BLF object ({obj_size} bytes, {size - off} in the file)")
            off = end + obj_size % 4


def _read_blf(p: Path) -> Iterator[can.Message]:
    _scan_blf(p)
    return _read_generic(p, can.BLFReader)


def _read_generic(p: Path, cls: type) -> Iterator[can.Message]:
    kind = p.suffix.lstrip(".").upper()
    try:
        reader = cls(str(p))
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{p}: byte 0: not a readable {kind} file ({type(e).__name__}: {e})") from None
    try:
        yield from _checked(
            reader,
            lambda why: LogError(f"{p}: byte {_tell(reader)}: malformed {kind} data ({why})"),
            lambda why: LogError(f"{p}: byte {_tell(reader)}: malformed {kind} frame: {why}"))
    finally:
        try:
            reader.stop()
        except Exception:  # noqa: BLE001
            pass


def _tell(reader: object) -> str:
    try:
        return str(reader.file.tell())  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001
        return "?"

"""CAN logs: a writer cheap enough for the 1 kHz loop (:mod:`.writer`), and a reader with clear errors
(:mod:`.reader`); the formats by suffix in :mod:`.formats`.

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

from hil.record.canlog.formats import SUPPORTED_SUFFIXES
from hil.record.canlog.reader import read_log
from hil.record.canlog.writer import CanLogWriter

__all__ = ["CanLogWriter", "read_log", "SUPPORTED_SUFFIXES"]

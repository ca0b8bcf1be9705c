"""A per-cycle record with bounded memory: fixed columns, one chunk of rows in memory, the rest in a spool file.

The daemons' records (:class:`hil.node.plant_model.PlantModel`, :class:`hil.node.speed_loop.SpeedLoop`) grow
with the run: 14 float64 columns at 1 kHz are ~6.7 MB a minute, so a 30-minute drive cycle held them all in
(locked) memory. A daemon hands its node ``record_store=RowSpool`` instead (the nodes stay free of I/O: the
store is injected); ``hil sim`` keeps the in-memory record.
"""

from __future__ import annotations

import os
import tempfile
from typing import IO

import numpy as np

__all__ = ["RowSpool", "SpooledArray"]

#: rows read from the spool file at a time when a column is read back (~7 MB for the plant's 14 columns)
READ_ROWS = 1 << 16


class RowSpool:
    """Fixed columns with bounded memory: ``chunk`` rows live in memory, every full chunk is appended to an
    unlinked spool file (raw float64 rows), so a run of any length keeps the same RSS.

    Rows are written in increasing order (``put(i, values)``); rows never written read as 0, as in a
    preallocated record. ``record`` gives column views indexed by the absolute row (the current chunk from
    memory, earlier rows from the file); :meth:`trimmed` the whole record.
    A spool file that cannot be written (disk full) costs the chunk's rows, counted in ``lost_rows``.
    """

    def __init__(self, fields: tuple[str, ...], chunk: int = 1024, directory: str | None = None) -> None:
        self.fields = tuple(fields)
        self.chunk = chunk
        self.block = np.zeros((chunk, len(self.fields)))
        self.base = 0  # absolute index of block[0]
        self.lost_rows = 0
        # unbuffered: a write that fails loses its own chunk and nothing else
        self._file: IO[bytes] = tempfile.TemporaryFile(prefix="hil-record-", dir=directory, buffering=0)
        self.record = {name: _SpooledColumn(self, i) for i, name in enumerate(self.fields)}

    def put(self, i: int, values: tuple[float, ...]) -> None:
        """Row ``i`` (>= every row put before)."""
        while i >= self.base + self.chunk:
            self._spill()
        self.block[i - self.base] = values

    def _spill(self) -> None:
        try:  # each chunk at its own place: a lost one leaves a hole (zeros), the later ones stay in place
            self._file.seek(self.base * self.block.shape[1] * 8)
            data = self.block.tobytes()
            if self._file.write(data) != len(data):
                raise OSError("short write")
        except OSError:
            self.lost_rows += self.chunk
        self.base += self.chunk
        self.block[:] = 0.0

    def trimmed(self, n: int) -> dict[str, SpooledArray]:
        """Columns of rows ``0 .. n-1`` (spool file + the chunk in memory; lost rows as 0), each read only when
        numpy asks for it (``np.asarray(column)``): saving them one after the other (``np.savez``) holds one
        column in memory, not the whole record."""
        return {name: SpooledArray(self, i, n) for i, name in enumerate(self.fields)}

    def column(self, col: int, n: int) -> np.ndarray:
        """Column ``col`` of rows ``0 .. n-1``, read from the file in slices of ``READ_ROWS`` rows."""
        width = self.block.shape[1]
        out = np.zeros(n)
        on_disk = min(n, self.base)
        fd = self._file.fileno()
        for start in range(0, on_disk, READ_ROWS):
            rows = min(READ_ROWS, on_disk - start)
            raw = os.pread(fd, rows * width * 8, start * width * 8)
            got = len(raw) // (width * 8)  # a lost chunk at the end of the file reads short: zeros
            if got:
                out[start:start + got] = np.frombuffer(raw, dtype=np.float64, count=got * width)[col::width]
        if n > self.base:
            out[self.base:n] = self.block[: n - self.base, col]
        return out

    def spilled_value(self, k: int, col: int) -> float:
        """Row ``k``'s column ``col`` from the spool file (0 where it was lost)."""
        raw = os.pread(self._file.fileno(), 8, (k * self.block.shape[1] + col) * 8)
        return float(np.frombuffer(raw, dtype=np.float64)[0]) if len(raw) == 8 else 0.0

    def close(self) -> None:
        self._file.close()


class _SpooledColumn:
    """``column[k]`` of a :class:`RowSpool` for rows still in memory."""

    __slots__ = ("_spool", "_col")

    def __init__(self, spool: RowSpool, col: int) -> None:
        self._spool = spool
        self._col = col

    def __getitem__(self, k: int) -> float:
        s = self._spool
        if k >= s.base:
            return float(s.block[k - s.base, self._col])
        return s.spilled_value(k, self._col)  # an earlier chunk (a stall crossed a chunk boundary)


class SpooledArray:
    """One column of a :class:`RowSpool` record, read when numpy converts it (``np.asarray``)."""

    __slots__ = ("_spool", "_col", "_n")

    def __init__(self, spool: RowSpool, col: int, n: int) -> None:
        self._spool, self._col, self._n = spool, col, n

    def __len__(self) -> int:
        return self._n

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        out = self._spool.column(self._col, self._n)
        return out if dtype is None else out.astype(dtype)

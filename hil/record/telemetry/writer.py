"""The recording writer: :class:`Recorder`, a cheap per-cycle recorder for the 1 kHz loops (see the package
docstring, "Hot path" and "Files")."""

from __future__ import annotations

import contextlib
import atexit
import logging
import threading
import time
import weakref
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from hil.errors import RecordingError
from hil.realtime.rt import demote_current_thread
from hil.record.layout import GROUPS
from hil.record.telemetry.entities import EVENTS_ENTITY, TIMELINE, _group_of, _plan, _static_styles, build_blueprint
from hil.record.telemetry.viewer import _YIELD_S, _parse_connect, _ViewerLink

log = logging.getLogger("hil.record.telemetry")

_CLOSE_FLUSH_TIMEOUT_S = 10.0
#: how long opening a recording's file sink may take: on a disk that is full from the start, rerun's
#: ``set_sinks`` never returns (its first write fails and it waits for a flush that cannot happen)
_OPEN_TIMEOUT_S = 20.0


def _in_background_thread(fn, *args, timeout_s: float | None = None):
    """Run ``fn(*args)`` in a fresh SCHED_OTHER thread and return its result (threads rerun spawns inherit it);
    TimeoutError if it has not returned after ``timeout_s`` (the thread is left behind: a daemon thread)."""
    box: dict[str, object] = {}

    def run() -> None:
        demote_current_thread()
        try:
            box["result"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller
            box["error"] = e

    th = threading.Thread(target=run, name="hil-telemetry-setup", daemon=True)
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise TimeoutError
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box.get("result")


def _space_left(directory: Path) -> str:
    """Why a file sink would not open: a full disk, named, or the time it waited."""
    import os

    try:
        st = os.statvfs(directory)
        if st.f_bavail * st.f_frsize < (1 << 20):
            return f"no space left on the device ({st.f_bavail * st.f_frsize // 1024} KiB free)"
    except OSError:
        pass
    return f"the file sink did not open within {_OPEN_TIMEOUT_S:g} s"


_LIVE: weakref.WeakSet[Recorder] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_all_at_exit() -> None:
    for rec in list(_LIVE):
        try:
            rec.close()
        except Exception:  # noqa: BLE001
            pass


class Recorder(contextlib.AbstractContextManager):
    """Record one process's signals of a run to a ``.rrd`` file (and optionally a live viewer).

    ``signals`` fixes the columns of :meth:`log`; unknown names raise ValueError here, not in the loop.
    Not fork-safe; create it in the process that logs. :meth:`log` may be called from one thread at a time;
    :meth:`event`, :meth:`flush` and :meth:`close` from any thread.

    Attributes: ``signals``, ``rrd_path``, ``recording_id``, ``application_id``, ``rows_logged`` (rows taken by
    :meth:`log`), ``rows_sent`` (rows handed to the SDK), ``error`` (first background failure as a
    :class:`RecordingError`, else None), ``viewer_status``.
    """

    enabled = True

    def __init__(
        self,
        *,
        signals: Sequence[str],
        recording_id: str,
        application_id: str = "hil-ev",
        rrd_path: Path | None = None,
        connect: str | None = None,
        flush_period_s: float = 0.5,
        blueprint: bool = True,
        decimation: dict[str, int] | None = None,
    ) -> None:
        self._closed = True  # until fully constructed (close() and log() are then no-ops)
        self._plan = _plan(signals)
        self.decimation = dict(decimation or {})
        bad = [g for g, f in self.decimation.items() if g not in GROUPS or int(f) != f or f < 1]
        if bad:
            raise ValueError(f"decimation: unknown group or factor for {bad}")
        self.signals: tuple[str, ...] = tuple(signals)
        if not (flush_period_s > 0):
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        if not recording_id:
            raise ValueError("recording_id must be a non-empty string")
        if rrd_path is None and connect is None:
            raise ValueError("Recorder needs rrd_path or connect (use Recorder.disabled() to record nothing)")
        if connect is not None:
            _parse_connect(connect)  # ValueError now rather than in the viewer thread
        self.recording_id = str(recording_id)
        self.application_id = application_id
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        self.flush_period_s = float(flush_period_s)
        self.error: RecordingError | None = None
        self.rows_logged = 0
        self.rows_sent = 0

        nsig = len(self.signals)
        # Rows per buffer: four flush periods at 1 kHz, at least 4096. Faster loops rotate buffers early.
        self._cap = max(4096, int(4 * self.flush_period_s * 1000))
        self._nsig = nsig
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._t, self._v = self._new_buffer()
        self._n = 0
        self._full: deque[tuple[np.ndarray, np.ndarray, int]] = deque()
        self._free: list[tuple[np.ndarray, np.ndarray]] = [self._new_buffer(), self._new_buffer()]
        self._events: list[tuple[float, str, str]] = []
        self._styles = _static_styles(self._plan)

        self._rec = self._open_file(blueprint) if self.rrd_path is not None else None  # None: viewer only
        # warm-up: the first TimeColumn / Scalars column construction imports extra modules (~0.3 s)
        rr.TimeColumn(TIMELINE, duration=np.zeros(1, dtype=np.int64))
        rr.Scalars.columns(scalars=np.zeros(2)).partition(np.array([2], dtype=np.int32))
        rr.TextLog.columns(text=["x"], level=["INFO"])

        self._viewer: _ViewerLink | None = None
        if connect is not None:
            self._viewer = _ViewerLink(connect, application_id, self.recording_id, blueprint, self._styles)
            self._viewer.start()

        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-telemetry", daemon=True)
        self._closed = False
        self._thread.start()
        global _ATEXIT_REGISTERED
        _LIVE.add(self)
        if not _ATEXIT_REGISTERED:
            atexit.register(_close_all_at_exit)  # runs before rerun's own atexit shutdown (LIFO)
            _ATEXIT_REGISTERED = True

    def _open_file(self, blueprint: bool) -> rr.RecordingStream:
        """Check that the file can be written, then open its stream from a SCHED_OTHER thread (the batcher and
        file-writer threads rerun starts inherit that)."""
        assert self.rrd_path is not None
        parent = self.rrd_path.parent
        if not parent.is_dir():
            raise RecordingError(f"{self.rrd_path}: cannot write recording: directory {parent} does not exist")
        try:
            with open(self.rrd_path, "wb"):
                pass
        except OSError as e:
            raise RecordingError(f"{self.rrd_path}: cannot write recording: {e.strerror or e}") from e
        try:
            return _in_background_thread(self._open_file_stream, blueprint, timeout_s=_OPEN_TIMEOUT_S)
        except TimeoutError:
            raise RecordingError(f"{self.rrd_path}: cannot write recording: {_space_left(parent)}") from None

    def _open_file_stream(self, blueprint: bool) -> rr.RecordingStream:
        stream = rr.RecordingStream(self.application_id, recording_id=self.recording_id)
        stream.set_log_time_enabled(False)
        try:
            stream.set_sinks(
                rr.FileSink(str(self.rrd_path)), default_blueprint=build_blueprint() if blueprint else None
            )
        except Exception as e:  # noqa: BLE001
            raise RecordingError(f"{self.rrd_path}: cannot write recording: {e}") from e
        for ent, style in self._styles:
            stream.log(ent, style, static=True)
        return stream

    # -------------------------------------------------------------------------------------------- hot path
    def log(self, t_s: float, values: Sequence[float]) -> None:
        """Record one row: ``values`` in the order of ``signals``, at ``sim_time = round(t_s·1e9) ns``.

        A few µs; never blocks on I/O. A wrong number of values raises ValueError. No-op after close().
        """
        if self._closed:
            return
        if len(values) != self._nsig:  # numpy would broadcast a 1-element row over all columns
            raise ValueError(f"log() got {len(values)} values for {self._nsig} signals")
        with self._lock:
            n = self._n
            if n == self._cap:
                n = self._rotate_locked()
            self._t[n] = t_s
            self._v[n] = values
            self._n = n + 1
            self.rows_logged += 1

    def event(self, t_s: float, text: str, level: str = "WARN") -> None:
        """A text entry at ``/events`` (faults and reactions), at sim time ``t_s``. Cheap; sent with the rows."""
        if self._closed:
            return
        with self._lock:
            self._events.append((float(t_s), str(text), str(level)))

    # -------------------------------------------------------------------------------------------- buffers
    def _new_buffer(self) -> tuple[np.ndarray, np.ndarray]:
        t = np.zeros(self._cap, dtype=np.float64)  # zeros: pages touched here, not in the loop
        v = np.zeros((self._cap, self._nsig), dtype=np.float64)
        return t, v

    def _rotate_locked(self) -> int:
        """Buffer full: hand it to the thread, continue in a spare one (allocated only if none is free)."""
        self._full.append((self._t, self._v, self._n))
        self._t, self._v = self._free.pop() if self._free else self._new_buffer()
        self._n = 0
        self._wake.set()
        return 0

    def _take_locked(self) -> tuple[list[tuple[np.ndarray, np.ndarray, int]], list[tuple[float, str, str]]]:
        batches = list(self._full)
        self._full.clear()
        if self._n:
            batches.append((self._t, self._v, self._n))
            self._t, self._v = self._free.pop() if self._free else self._new_buffer()
            self._n = 0
        events, self._events = self._events, []
        return batches, events

    # -------------------------------------------------------------------------------------------- sending
    def _run(self) -> None:
        demote_current_thread()
        while not self._stop.is_set():
            self._wake.wait(self.flush_period_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            self._drain(yield_gil=True)

    def _drain(self, *, yield_gil: bool) -> None:
        with self._send_lock:
            with self._lock:
                batches, events = self._take_locked()
            for t, v, n in batches:
                try:
                    self._send_rows(t[:n], v[:n], yield_gil)
                except Exception as e:  # noqa: BLE001 - never let the SDK kill the thread
                    self._fail(f"sending {n} rows failed: {e}")
                with self._lock:
                    if len(self._free) < 2:
                        self._free.append((t, v))
            if events:
                try:
                    self._send_events(events)
                except Exception as e:  # noqa: BLE001
                    self._fail(f"sending {len(events)} events failed: {e}")

    def _fail(self, msg: str) -> None:
        where = self.rrd_path if self.rrd_path is not None else "viewer stream"
        if self.error is None:
            self.error = RecordingError(f"{where}: {msg}")
        log.error("%s: %s", where, msg)

    def _send_rows(self, t: np.ndarray, v: np.ndarray, yield_gil: bool) -> None:
        n_all = len(t)
        ns_all = np.rint(t * 1e9).astype(np.int64)
        full_index = rr.TimeColumn(TIMELINE, duration=ns_all.view("timedelta64[ns]"))
        rows = self.rows_sent + np.arange(n_all)
        batch = []
        v_all = v
        for ent, idx, names in self._plan:
            factor = self.decimation.get(_group_of(ent), 1)
            if factor > 1:
                keep = rows % factor == 0
                if not keep.any():
                    continue
                v = v_all[keep]
                n = len(v)
                index = rr.TimeColumn(TIMELINE, duration=ns_all[keep].view("timedelta64[ns]"))
            else:
                v, n, index = v_all, n_all, full_index
            # Each step holds the GIL for ~30-300 µs; a short real sleep in between lets a waiting control loop
            # take the GIL (after sleep(0) this thread may well take it straight back).
            if yield_gil:
                time.sleep(_YIELD_S)
            k = len(names)
            if k == 1:
                cols = rr.Scalars.columns(scalars=np.ascontiguousarray(v[:, idx[0]]))
            else:
                cols = rr.Scalars.columns(scalars=v[:, idx].ravel()).partition(np.full(n, k, dtype=np.int32))
            if yield_gil:
                time.sleep(_YIELD_S)
            if self._rec is not None:
                self._rec.send_columns(ent, indexes=[index], columns=cols)
            batch.append((ent, index, cols))
        self.rows_sent += n_all
        if self._viewer is not None:
            self._viewer.submit(batch)

    def _send_events(self, events: list[tuple[float, str, str]]) -> None:
        ns = np.rint(np.array([e[0] for e in events], dtype=np.float64) * 1e9).astype(np.int64)
        index = rr.TimeColumn(TIMELINE, duration=ns.view("timedelta64[ns]"))
        cols = rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events])
        if self._rec is not None:
            self._rec.send_columns(EVENTS_ENTITY, indexes=[index], columns=cols)
        if self._viewer is not None:
            self._viewer.submit([(EVENTS_ENTITY, index, cols)])

    # -------------------------------------------------------------------------------------------- control
    @property
    def viewer_status(self) -> str | None:
        """None without ``connect``; else ``connected: URL``, ``serving: URL``, ``unreachable: ...``, ``lost: ...``."""
        return self._viewer.status if self._viewer is not None else None

    def flush(self) -> None:
        """Send every row logged so far and wait until the file has it. Costs ms: not for the hot path."""
        if self._closed:
            return
        self._drain(yield_gil=False)
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=_CLOSE_FLUSH_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001
            self._fail(f"flush failed: {e}")

    def close(self) -> None:
        """Send everything logged so far, flush, write the file footer, stop the threads. Idempotent.

        Safe in ``finally`` after a SIGTERM handler raised SystemExit. Errors are recorded in ``error``, not raised.
        """
        if self._closed:
            return
        self._closed = True  # log()/event() are no-ops from here on
        _LIVE.discard(self)
        try:
            self._stop.set()
            self._wake.set()
            self._thread.join(timeout=_CLOSE_FLUSH_TIMEOUT_S)
            self._drain(yield_gil=False)
            if self._rec is not None:
                try:
                    self._rec.flush(timeout_sec=_CLOSE_FLUSH_TIMEOUT_S)
                except Exception as e:  # noqa: BLE001
                    self._fail(f"flush at close failed: {e}")
        finally:
            try:
                if self._rec is not None:
                    self._rec.disconnect()  # closes the file sink: writes the footer
            except Exception as e:  # noqa: BLE001
                self._fail(f"closing the recording failed: {e}")
            if self._viewer is not None:
                self._viewer.stop(timeout=3.0)

    def __exit__(self, *exc_info: object) -> None:  # __enter__ (returns self): AbstractContextManager
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Recorder({self.recording_id!r}, {len(self.signals)} signals, {self.rrd_path}, {state})"

    @classmethod
    def disabled(cls, signals: Sequence[str] = ()) -> Recorder:
        """A recorder that records nothing, with the same API (``enabled`` is False)."""
        return _NullRecorder(signals)


class _NullRecorder(Recorder):
    """Null object: every method does nothing."""

    enabled = False

    def __init__(self, signals: Sequence[str] = ()) -> None:  # noqa: D107 - no super().__init__ on purpose
        self._closed = True
        self.signals = tuple(signals)
        self.recording_id = ""
        self.application_id = ""
        self.rrd_path = None
        self.flush_period_s = 0.0
        self.error = None
        self.rows_logged = 0
        self.rows_sent = 0
        self._viewer = None

    def log(self, t_s: float, values: Sequence[float]) -> None:
        pass

    def event(self, t_s: float, text: str, level: str = "WARN") -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __repr__(self) -> str:
        return "Recorder.disabled()"

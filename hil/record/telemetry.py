"""Run recording to Rerun: a cheap per-cycle recorder for the 1 kHz loops, and read-back helpers.

This is the only module of the rig that imports :mod:`rerun` (its API changes between releases; this file is
written against rerun-sdk 0.46.x).

Hot path
--------
``Recorder.log(t_s, values)`` copies one row into a preallocated numpy buffer under a lock (about 1 µs with warm
caches, 5-9 µs p50 in a loop that sleeps between cycles, see ``tools/bench_telemetry.py``). A background thread wakes every ``flush_period_s`` (default 0.5 s), takes the
filled part of the buffer (the loop continues in a spare buffer) and sends it with ``send_columns``: one call
per *entity*, each entity holding several signals (a multi-series ``Scalars``) on the ``sim_time`` timeline.
If a buffer fills up between two flushes (a loop running faster than real time) the loop switches to a spare
buffer and wakes the thread; rows are never dropped. The thread pauses 0.1 ms between Rerun calls so that a
waiting loop gets the GIL.

Entities
--------
Signals are named ``"group/signal"`` (see :data:`GROUPS`). A recorder that logs *all* signals of a group writes
them as one multi-series entity ``/group`` (one time column and one row id per row for the whole group); a
recorder that logs only some signals of a group writes each of them as its own entity ``/group/signal``, so
that two processes can split a group between them without overwriting each other. Two recorders must not both
log a complete group (they would write the same entity twice). Faults and reactions go to ``/events`` as
``TextLog``.

One recording, two processes
----------------------------
Plant and controller each create a :class:`Recorder` with the same ``application_id`` and ``recording_id`` and
their own ``rrd_path``; exactly one of them passes ``blueprint=True``. :func:`merge_recordings` joins the files
into one recording (``rerun rrd merge``), :func:`verify_recording` runs ``rerun rrd verify``.

Files
-----
``close()`` (also on ``SystemExit`` from a SIGTERM handler, on leaving the ``with`` block, and at interpreter exit
for recorders still open) sends every row logged so far, flushes and disconnects, which writes the RRD footer.
Size (measured, ``tools/bench_telemetry.py``): about 0.9 MB per minute per *entity* at 1 kHz (its time column
and row ids) plus up to 0.48 MB per minute per signal (float64; constant or integer-valued signals compress),
so the plant's 20 signals in 8 group entities take ~13-14 MB/min, the controller's 9 in 4 entities ~6-8 MB/min.
One entity for all signals of a process would be ~6.6 MB/min for 20 signals, but would lose the per-group entity
paths of the design. ``rerun rrd optimize`` is *not* run at close: it takes 0.1-0.2 s per minute of recording
and gains under 3 % here (0.5 s batches are already large chunks), and the SIGTERM path should not pay it. Use
:func:`optimize_recording` after a run if wanted.

Real time
---------
The background threads (and the batcher and file-writer threads rerun starts for the file stream) run
SCHED_OTHER even when the Recorder is created from a SCHED_FIFO loop. rerun's tokio and jemalloc threads start
when ``rerun`` is first imported: import this module before switching the process to real time. The Rerun calls
of the background thread still hold the GIL for about 30-300 µs each; a loop that must not see that at all
should log through a separate recorder process.

Live viewer (``connect``)
-------------------------
``connect="rerun+http://HOST:PORT/proxy"`` (or ``"HOST:PORT"``, or ``"PORT"``) streams to a running viewer or
``rerun --serve-grpc`` proxy *in addition to* the file, through a second ``RecordingStream`` owned by its own
thread, so the file never waits for the viewer. Measured with rerun-sdk 0.46: a ``GrpcSink`` whose server is
down blocks 5 s in ``set_sinks``, 5 s in ``disconnect`` and 5 s at exit, and buffers everything sent to it
without bound (rerun-io/rerun#11519); one whose port is held by something that is not a gRPC server blocks
``set_sinks`` and the exit-time flush *forever*. So the viewer thread first probes the address (TCP connect,
then the HTTP/2 preface, 0.5 s timeout) and creates the gRPC sink only when a gRPC server answers. While none
does, live data is dropped (the file keeps everything) and the probe is repeated every 3 s: start the viewer
whenever, it gets the data from then on. When a connected viewer goes away the SDK reports the connection as
severed within one flush; the thread drops that stream (immediately, no memory kept) and goes back to probing.
A viewer that stalls for more than 2 s on a flush is dropped the same way (not measured: how long rerun's
``disconnect`` then waits; it only delays the viewer thread, and close() waits for that thread at most 3 s).
Batches waiting for the viewer thread sit in a bounded queue (32 batches, oldest dropped). So an unreachable
viewer costs one probe every 3 s and nothing else: no blocking, no memory growth, close() as fast as without.

``connect="serve"`` or ``"serve:PORT"`` instead hosts a gRPC server on 127.0.0.1 only (``GrpcServerSink``,
memory capped at 64 MiB, oldest data dropped first) that viewers connect to with
``rerun --connect rerun+http://127.0.0.1:PORT/proxy``. :attr:`Recorder.viewer_status` says what the live link
is doing.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import socket
import subprocess
import threading
import time
import urllib.parse
import warnings
import weakref
from collections import defaultdict, deque
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from hil.errors import RecordingError
from hil.record.layout import GROUPS, SIGNALS, SLOW_GROUPS
from hil.realtime.rt import demote_current_thread

__all__ = [
    "GROUPS",
    "SIGNALS",
    "SLOW_GROUPS",
    "TIMELINE",
    "EVENTS_ENTITY",
    "Recorder",
    "build_blueprint",
    "merge_recordings",
    "verify_recording",
    "optimize_recording",
    "read_recording",
    "read_events",
    "view",
    "rerun_cli",
]

log = logging.getLogger("hil.record.telemetry")

#: Panel titles of the default blueprint (one time-series panel per group).
_PANEL_TITLES: dict[str, str] = {
    "speed": "Speed [rpm]",
    "current": "Currents [A]",
    "torque": "Torque [N·m]",
    "observer": "Disturbance observer",
    "vehicle": "Vehicle",
    "inverter": "Inverter",
    "timing/plant": "Timing plant [µs]",
    "timing/ctrl": "Timing controller [µs]",
    "e2e/plant": "E2E plant",
    "e2e/ctrl": "E2E controller",
}

TIMELINE = "sim_time"
EVENTS_ENTITY = "/events"

_SERVE_MEMORY_LIMIT = "64MiB"
_VIEWER_QUEUE_BATCHES = 32
_VIEWER_RETRY_S = 3.0
_VIEWER_PROBE_TIMEOUT_S = 0.5
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS
_VIEWER_FLUSH_TIMEOUT_S = 2.0
_CLOSE_FLUSH_TIMEOUT_S = 10.0
_YIELD_S = 1e-4  # background thread: pause between Rerun calls so the control loop gets the GIL



def _in_background_thread(fn, *args):
    """Run ``fn(*args)`` in a fresh SCHED_OTHER thread and return its result (threads rerun spawns inherit it)."""
    box: dict[str, object] = {}

    def run() -> None:
        demote_current_thread()
        try:
            box["result"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller
            box["error"] = e

    th = threading.Thread(target=run, name="hil-telemetry-setup", daemon=True)
    th.start()
    th.join()
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box.get("result")


# ------------------------------------------------------------------------------------------------ entity plan
def _split(name: str) -> tuple[str, str]:
    group, _, signal = name.rpartition("/")
    return group, signal


def _group_of(entity: str) -> str:
    """The GROUPS key of an entity path ``/group`` or ``/group/signal``."""
    path = entity.lstrip("/")
    for g in GROUPS:
        if path == g or path.startswith(g + "/") and path[len(g) + 1:] in GROUPS[g]:
            return g
    return path


def _plan(signals: Sequence[str]) -> list[tuple[str, np.ndarray, tuple[str, ...]]]:
    """Map a recorder's signals to entities: ``[(entity_path, column indices, flat names)]``.

    Raises ValueError on unknown or repeated names.
    """
    if isinstance(signals, str):
        raise ValueError("signals must be a sequence of names, not one string")
    index: dict[str, int] = {}
    for i, name in enumerate(signals):
        if not isinstance(name, str) or name not in SIGNALS:
            raise ValueError(
                f"unknown telemetry signal {name!r}; known groups: "
                + "; ".join(f"{g}: {', '.join(s)}" for g, s in GROUPS.items())
            )
        if name in index:
            raise ValueError(f"telemetry signal {name!r} listed twice")
        index[name] = i
    plan = []
    for group, sigs in GROUPS.items():
        present = [s for s in sigs if f"{group}/{s}" in index]
        if not present:
            continue
        if len(present) == len(sigs):
            names = tuple(f"{group}/{s}" for s in sigs)
            plan.append((f"/{group}", np.array([index[n] for n in names], dtype=np.intp), names))
        else:
            for s in present:
                n = f"{group}/{s}"
                plan.append((f"/{n}", np.array([index[n]], dtype=np.intp), (n,)))
    return plan


def _entity_signals() -> dict[str, tuple[str, ...]]:
    """Every entity path a Recorder can write → the flat names of its series, in column order."""
    out: dict[str, tuple[str, ...]] = {}
    for group, sigs in GROUPS.items():
        out[f"/{group}"] = tuple(f"{group}/{s}" for s in sigs)
        for s in sigs:
            out[f"/{group}/{s}"] = (f"{group}/{s}",)
    return out


_ENTITY_SIGNALS = _entity_signals()


def build_blueprint() -> rrb.Blueprint:
    """The default layout: one time-series panel per signal group (x axes linked), and the event log."""
    full = rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    link = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    views: list[rrb.View] = [
        rrb.TimeSeriesView(
            name=_PANEL_TITLES.get(group, group),
            origin=f"/{group}",
            contents=f"/{group}/**",  # the multi-series entity /group and per-signal /group/<signal>
            time_ranges=full,
            axis_x=link,
            plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=True),
        )
        for group in GROUPS
    ]
    views.append(rrb.TextLogView(name="Events", origin=EVENTS_ENTITY))
    return rrb.Blueprint(
        rrb.Grid(*views, grid_columns=2),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=True,
    )


def _static_styles(plan: Iterable[tuple[str, np.ndarray, tuple[str, ...]]]) -> list[tuple[str, object]]:
    """Series names per entity, logged once as static data."""
    return [(ent, rr.SeriesLines(names=[_split(n)[1] for n in names])) for ent, _, names in plan]


# ------------------------------------------------------------------------------------------------ viewer link
def _parse_connect(connect: str) -> tuple[str, str, int]:
    """``connect`` → ``("client", url, port)`` or ``("serve", "127.0.0.1", port)``."""
    c = connect.strip()
    if c == "serve" or c.startswith("serve:"):
        port_s = c[len("serve:") :] if c.startswith("serve:") else "9876"
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"--rerun-connect {connect!r}: expected serve or serve:PORT") from None
        return "serve", "127.0.0.1", port
    if c.isdigit():
        c = f"127.0.0.1:{c}"
    if "://" not in c:
        c = f"rerun+http://{c}/proxy"
    u = urllib.parse.urlsplit(c)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise ValueError(
            f"--rerun-connect {connect!r}: expected rerun+http://HOST:PORT/proxy, HOST:PORT, PORT or serve[:PORT]"
        )
    port = u.port or (443 if u.scheme in ("rerun", "rerun+https") else 9876)
    if not u.path or u.path == "/":
        c = urllib.parse.urlunsplit((u.scheme, u.netloc, "/proxy", "", ""))
    return "client", c, port


class _ViewerLink(threading.Thread):
    """Owns the live-viewer RecordingStream; never lets the viewer block the file or grow memory."""

    def __init__(self, connect: str, application_id: str, recording_id: str, blueprint: bool, styles):
        super().__init__(name="hil-telemetry-viewer", daemon=True)
        self.mode, self.target, self.port = _parse_connect(connect)
        self._app = application_id
        self._rid = recording_id
        self._blueprint = blueprint
        self._styles = styles
        self._queue: deque = deque(maxlen=_VIEWER_QUEUE_BATCHES)
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._stream: rr.RecordingStream | None = None
        self._next_try = 0.0
        self.status = "starting"
        self.batches_dropped = 0

    def submit(self, batch: list[tuple[str, object, object]]) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.batches_dropped += 1
        self._queue.append(batch)
        self._wake.set()

    def stop(self, timeout: float) -> None:
        self._halt.set()
        self._wake.set()
        self.join(timeout)

    def _reachable(self) -> bool:
        """Something speaking HTTP/2 (gRPC) listens at the target? Never lets rerun connect to anything else.

        A GrpcSink whose server never completes the HTTP/2 handshake (a wrong port that some other service
        accepts) blocks ``set_sinks`` and, at interpreter exit, rerun's shutdown flush, without end. So for
        ``rerun+http`` the probe sends the HTTP/2 client preface and wants the server's SETTINGS frame back.
        """
        u = urllib.parse.urlsplit(self.target)
        try:
            with socket.create_connection((u.hostname or "127.0.0.1", self.port), timeout=_VIEWER_PROBE_TIMEOUT_S) as s:
                if u.scheme != "rerun+http":
                    return True  # TLS: a TCP connect is all we can check cheaply
                s.settimeout(_VIEWER_PROBE_TIMEOUT_S)
                s.sendall(_H2_PREFACE)
                head = b""
                while len(head) < 9:
                    chunk = s.recv(9 - len(head))
                    if not chunk:
                        return False
                    head += chunk
                return head[3] == 0x04  # frame type SETTINGS
        except OSError:
            return False

    def _open(self) -> None:
        if self.mode == "client" and not self._reachable():
            self.status = f"unreachable: no gRPC server at {self.target}; live data dropped, retrying"
            return
        stream = rr.RecordingStream(self._app, recording_id=self._rid, send_properties=False)
        stream.set_log_time_enabled(False)
        bp = build_blueprint() if self._blueprint else None
        if self.mode == "serve":
            sink = rr.GrpcServerSink(
                bind_ip="127.0.0.1", port=self.port, server_memory_limit=_SERVE_MEMORY_LIMIT
            )
            where = sink.uri
        else:
            sink = rr.GrpcSink(self.target)
            where = self.target
        stream.set_sinks(sink, default_blueprint=bp)
        for ent, style in self._styles:
            stream.log(ent, style, static=True)
        self._stream = stream
        self.status = f"{'serving' if self.mode == 'serve' else 'connected'}: {where}"

    def _drop_stream(self, why: str) -> None:
        stream, self._stream = self._stream, None
        self.status = f"lost: {why}; live data dropped, retrying"
        if stream is not None:
            try:
                stream.disconnect()
            except Exception:  # noqa: BLE001 - a dead viewer must never take the recorder down
                pass

    def run(self) -> None:
        demote_current_thread()
        try:
            while not self._halt.is_set():
                self._wake.wait(1.0)
                self._wake.clear()
                if self._stream is None and time.monotonic() >= self._next_try:
                    try:
                        self._open()
                    except Exception as e:  # noqa: BLE001
                        self.status = f"failed: {e}; retrying"
                    if self._stream is None:
                        self._next_try = time.monotonic() + _VIEWER_RETRY_S
                if self._stream is None:
                    self._queue.clear()
                    continue
                sent = False
                while self._queue:
                    for ent, idx, cols in self._queue.popleft():
                        self._stream.send_columns(ent, indexes=[idx], columns=cols)
                        time.sleep(_YIELD_S)  # let the control loop have the GIL
                    sent = True
                if sent:
                    try:
                        self._stream.flush(timeout_sec=_VIEWER_FLUSH_TIMEOUT_S)
                    except Exception as e:  # noqa: BLE001 - severed or stalled: drop it
                        self._drop_stream(str(e).splitlines()[0] if str(e) else type(e).__name__)
                        self._next_try = time.monotonic() + _VIEWER_RETRY_S
        finally:
            stream, self._stream = self._stream, None
            if stream is not None:
                try:
                    stream.flush(timeout_sec=1.0)
                except Exception:  # noqa: BLE001
                    pass
                try:
                    stream.disconnect()
                except Exception:  # noqa: BLE001
                    pass
            self.status = "closed"


# ------------------------------------------------------------------------------------------------ recorder
_LIVE: weakref.WeakSet[Recorder] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_all_at_exit() -> None:
    for rec in list(_LIVE):
        try:
            rec.close()
        except Exception:  # noqa: BLE001
            pass


class Recorder:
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

        if self.rrd_path is not None:
            parent = self.rrd_path.parent
            if not parent.is_dir():
                raise RecordingError(f"{self.rrd_path}: cannot write recording: directory {parent} does not exist")
            try:
                with open(self.rrd_path, "wb"):
                    pass
            except OSError as e:
                raise RecordingError(f"{self.rrd_path}: cannot write recording: {e.strerror or e}") from e
            # created from a SCHED_OTHER thread: the batcher and file-writer threads rerun starts inherit that
            self._rec = _in_background_thread(self._open_file_stream, blueprint)
        else:
            self._rec = None  # viewer only, no file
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

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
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


# ------------------------------------------------------------------------------------------------ CLI helpers
def rerun_cli() -> str:
    """Path of the real ``rerun`` binary bundled with rerun-sdk (not the Python wrapper, which orphans it on SIGTERM)."""
    try:
        import rerun_cli as _rc  # noqa: PLC0415 - the binary's package, not the rerun API

        exe = Path(_rc.__file__).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found:
        return found
    raise RecordingError("the rerun CLI was not found (it ships with rerun-sdk: pip install rerun-sdk)")


def _run_cli(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(
            [rerun_cli(), *args], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
        )
    except subprocess.TimeoutExpired as e:
        raise RecordingError(f"rerun {' '.join(args)}: no answer after {timeout:.0f} s") from e


def _cli_message(proc: subprocess.CompletedProcess) -> str:
    """The useful lines of the CLI's output (without its first-run analytics banner and log prefixes)."""
    lines = [ln.strip() for ln in (proc.stdout + "\n" + proc.stderr).splitlines()]
    keep = []
    banner = False
    for ln in lines:
        if ln.startswith("Welcome to Rerun"):
            banner = True
        if banner:
            if ln.startswith("Happy Rerunning"):
                banner = False
            continue
        if ln:
            keep.append(ln)
    return "; ".join(keep) if keep else f"exit status {proc.returncode}"


def _require_file(path: Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such recording")
    return p


def merge_recordings(inputs: list[Path], out: Path) -> Path:
    """Merge ``.rrd`` files (e.g. plant.rrd and ctrl.rrd with one recording_id) into ``out`` (``rerun rrd merge``).

    Inputs without a footer (a process that was killed) are still merged. Raises RecordingError.
    """
    if not inputs:
        raise RecordingError(f"{out}: nothing to merge")
    paths = [str(_require_file(p)) for p in inputs]
    out = Path(out)
    if str(out.resolve()) in {str(Path(p).resolve()) for p in paths}:
        raise RecordingError(f"{out}: merge output must not be one of its inputs")
    proc = _run_cli(["rrd", "merge", *paths, "-o", str(out)], timeout=300)
    if proc.returncode != 0 or not out.is_file():
        raise RecordingError(f"{out}: rerun rrd merge failed: {_cli_message(proc)}")
    return out


def optimize_recording(inp: Path, out: Path) -> Path:
    """Compact ``inp`` into ``out`` (``rerun rrd optimize``): fewer, larger chunks; adds a missing footer."""
    src = _require_file(inp)
    proc = _run_cli(["rrd", "optimize", str(src), "-o", str(out)], timeout=300)
    if proc.returncode != 0 or not Path(out).is_file():
        raise RecordingError(f"{out}: rerun rrd optimize failed: {_cli_message(proc)}")
    return Path(out)


def verify_recording(path: Path) -> tuple[bool, str]:
    """``rerun rrd verify``: ``(True, message)`` if the file decodes and has its footer, else ``(False, why)``."""
    p = Path(path)
    if not p.is_file():
        return False, f"{p}: no such recording"
    try:
        proc = _run_cli(["rrd", "verify", str(p)], timeout=120)
    except RecordingError as e:
        return False, str(e)
    return proc.returncode == 0, f"{p}: {_cli_message(proc)}"


# ------------------------------------------------------------------------------------------------ read-back
def _open_reader(path: Path) -> tuple[Path, RrdReader]:
    p = _require_file(path)
    try:
        with warnings.catch_warnings():  # "no footer": fine here, stream() reads the complete prefix
            warnings.filterwarnings("ignore", message=".*no footer.*")
            return p, RrdReader(p)
    except Exception as e:  # noqa: BLE001 - the reader raises various things on garbage
        raise RecordingError(f"{p}: not a readable Rerun recording: {e}") from e


def _chunks(p: Path, reader: RrdReader):
    try:
        stores = reader.recordings()
        for store in stores:
            yield from reader.stream(store=store)
    except RecordingError:
        raise
    except Exception as e:  # noqa: BLE001
        raise RecordingError(f"{p}: cannot read recording: {e}") from e


def read_recording(path: Path, *, time_ns: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read the scalar signals back: ``{"group/signal": (t, v)}``, sorted by time.

    ``t`` is ``sim_time`` in seconds (float64; the file stores int64 ns, so ``t`` is exact to 1 ns), or the
    int64 ns themselves with ``time_ns=True``; ``v`` is float64, bit-exact. Works on files without a footer
    (a killed process) and on merged files. Raises RecordingError.
    """
    p, reader = _open_reader(Path(path))
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for ch in _chunks(p, reader):
        if ch.is_static:
            continue
        names = _ENTITY_SIGNALS.get(ch.entity_path)
        if names is None:
            continue
        rb = ch.to_record_batch()
        schema = rb.schema.names
        if TIMELINE not in schema or "Scalars:scalars" not in schema:
            continue
        t = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        col = rb.column("Scalars:scalars")
        lengths = pc.list_value_length(col).fill_null(0).to_numpy(zero_copy_only=False)
        k = len(names)
        flat = pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
        if np.all(lengths == k):
            vals = flat.reshape(-1, k)
        else:  # rows of another shape (not written by Recorder): keep only the complete ones
            ok = lengths == k
            starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))[ok]
            vals = flat[starts[:, None] + np.arange(k)] if ok.any() else np.empty((0, k))
            t = t[ok]
        for j, name in enumerate(names):
            parts[name].append((t, vals[:, j]))
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, segs in parts.items():
        t = np.concatenate([s[0] for s in segs])
        v = np.concatenate([s[1] for s in segs])
        order = np.argsort(t, kind="stable")
        t, v = t[order], np.ascontiguousarray(v[order])
        out[name] = (t if time_ns else t / 1e9, v)
    return out


def read_events(path: Path) -> list[tuple[float, str, str]]:
    """The ``/events`` entries: ``[(t_s, level, text)]`` sorted by time. Raises RecordingError."""
    p, reader = _open_reader(Path(path))
    out: list[tuple[int, str, str]] = []
    for ch in _chunks(p, reader):
        if ch.is_static or ch.entity_path != EVENTS_ENTITY:
            continue
        rb = ch.to_record_batch()
        if TIMELINE not in rb.schema.names or "TextLog:text" not in rb.schema.names:
            continue
        t = rb.column(TIMELINE).cast(pa.int64()).to_pylist()
        texts = rb.column("TextLog:text").to_pylist()
        levels = (
            rb.column("TextLog:level").to_pylist() if "TextLog:level" in rb.schema.names else [None] * len(t)
        )
        for ti, tx, lv in zip(t, texts, levels):
            out.append((ti, (lv or [""])[0] if lv else "", (tx or [""])[0] if tx else ""))
    out.sort(key=lambda e: e[0])
    return [(ti / 1e9, lv, tx) for ti, lv, tx in out]


# ------------------------------------------------------------------------------------------------ viewer
def view(path: Path) -> str:
    """Open the Rerun viewer on ``path`` when there is a display; otherwise say how to open it. Returns a message."""
    p = _require_file(Path(path))
    exe = rerun_cli()
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        try:
            proc = subprocess.Popen(
                [exe, str(p)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError as e:
            raise RecordingError(f"{p}: cannot start the Rerun viewer: {e}") from e
        return f"opened the Rerun viewer on {p} (pid {proc.pid})"
    return (
        f"no display (DISPLAY/WAYLAND_DISPLAY unset): on a machine with a display run `rerun {p}`, "
        f"or serve it to a browser with `rerun --serve-web {p} --bind 127.0.0.1` "
        f"and open http://127.0.0.1:9090 (forward the port with ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876)"
    )

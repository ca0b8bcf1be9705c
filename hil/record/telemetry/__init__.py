"""Run recording to Rerun: a cheap per-cycle recorder for the 1 kHz loops, a live viewer link, and read-back.

This package is the only part of the rig that imports :mod:`rerun` (its API changes between releases; it is
written against rerun-sdk 0.46.x). By job: :mod:`.writer` (:class:`Recorder`), :mod:`.viewer` (the live link),
:mod:`.reader` (read-back, merge, verify, view), :mod:`.entities` (entity paths and the blueprint).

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

import rerun as rr  # noqa: F401  (its version is part of what a benchmark reports)

from hil.record.layout import GROUPS, SIGNALS, SLOW_GROUPS
from hil.record.telemetry.entities import EVENTS_ENTITY, TIMELINE, build_blueprint
from hil.record.telemetry.reader import (merge_recordings, optimize_recording, read_events, read_recording,
                                         rerun_cli, verify_recording, view)
from hil.record.telemetry.viewer import _parse_connect  # noqa: F401  (tests check the accepted forms)
from hil.record.telemetry.writer import Recorder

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

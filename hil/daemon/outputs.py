"""A daemon's outputs at its I/O edge: recording and CAN log opened, per-cycle record and stats written."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from hil.daemon.common import DaemonOutputs


def write_json(path: Path, data: dict[str, Any]) -> None:
    from hil.record.outputs import atomic_json

    atomic_json(path, data)


def open_outputs(out: DaemonOutputs, signals: tuple[str, ...], *, blueprint: bool) -> tuple[Any, Any]:
    """(recorder, CAN log writer) for a daemon's outputs; None where not asked for."""
    import uuid

    log = rec = None
    if out.can_log is not None:
        from hil.record.canlog import CanLogWriter

        log = CanLogWriter(out.can_log)
    if out.rrd is not None or out.rerun_connect is not None:
        from hil.record.recorder_proc import RecorderProcess
        from hil.record.layout import SLOW_GROUPS

        try:
            rec = RecorderProcess(signals=signals, recording_id=out.recording_id or str(uuid.uuid4()),
                                  rrd_path=out.rrd, connect=out.rerun_connect, blueprint=blueprint,
                                  decimation=SLOW_GROUPS)
        except BaseException:
            if log is not None:
                log.close()
            raise
    return rec, log


def finish_outputs(out: DaemonOutputs, record: dict[str, Any], rec: Any, log: Any, bus: can.BusABC | None,
                   rt_report: Any, stats: Callable[[], dict[str, Any]], opened: Sequence[str] = ()) -> list[str]:
    """A daemon's last act: release the RT set-up, save and close everything, write the stats JSON.
    Returns what could not be written (also in the stats as ``output_errors``), after ``opened``: what
    could not even be opened."""
    if rt_report is not None:
        rt_report.release()
    errors = [*opened, *close_outputs(out, record, rec, log, bus)]
    data = stats()
    if errors:
        data["output_errors"] = errors
    if out.stats is not None:
        try:
            write_json(out.stats, data)
        except OSError as exc:
            errors.append(f"stats: {exc}")
    return errors


def close_outputs(out: DaemonOutputs, record: dict[str, Any], rec: Any, log: Any,
                  bus: can.BusABC | None) -> list[str]:
    """Save the per-cycle record, close recording, log and bus; return what could not be written."""
    from hil.record.signals import save

    errors: list[str] = []
    if out.signals is not None:
        try:
            save(out.signals, record)
        except OSError as exc:
            errors.append(f"signals: {exc}")
    for closer, what in ((rec, "recording"), (log, "CAN log")):
        if closer is not None:
            try:
                closer.close()
            except Exception as exc:  # noqa: BLE001 - report, keep closing the rest
                errors.append(f"{what}: {exc}")
            if getattr(closer, "error", None) is not None:  # the CAN log keeps its last good flush, says so
                errors.append(f"{what}: {closer.error}")
    if bus is not None:
        bus.shutdown()
    return errors

"""Reading recordings back and the file tools of the bundled ``rerun`` CLI: read-back of the scalar signals and
the events (exact), merge, optimize, verify, and opening the viewer on a file."""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from rerun.chunk import RrdReader

from hil.errors import RecordingError
from hil.record.telemetry.entities import _ENTITY_SIGNALS, EVENTS_ENTITY, TIMELINE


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

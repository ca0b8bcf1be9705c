"""Output files that are either whole or absent.

- :func:`check_out_dir` / :func:`check_out_file`: before any work, make sure an output directory (or a file's
  directory) exists or can be created and takes a file: not a file itself, not under a file, not read-only,
  not full. One-line :class:`~hil.errors.RecordingError` otherwise (the CLIs exit 2).
- :func:`atomic_write`: write through a temporary file in the same directory, ``fsync`` it, then ``rename``
  it over the target; on any failure (ENOSPC, EROFS, EIO, ...) the temporary file is removed, the previous
  target (if any) stays as it was, and the error names the file.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from hil.errors import RecordingError


def _why(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.EROFS:
        return "read-only file system"
    return exc.strerror or type(exc).__name__


def check_out_dir(path: Path, what: str = "--out") -> Path:
    """Create ``path`` if needed and prove a file can be written there; raise one line otherwise."""
    p = Path(path)
    for parent in (p, *p.parents):
        if parent.exists() and not parent.is_dir():
            where = "is a file" if parent == p else f"is under {parent}, which is a file"
            raise RecordingError(f"{what} {p}: {where}, not a directory")
        if parent.exists():
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".hil-probe-", dir=p)
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise RecordingError(f"{what} {p}: cannot write there: {_why(exc)}") from None
    return p


def check_out_file(path: Path | None, what: str) -> None:
    """For an output file option (``--rrd FILE``...): not a directory, and its directory takes files."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise RecordingError(f"{what} {p}: is a directory, not a file")
    check_out_dir(p.parent if str(p.parent) else Path("."), what=f"{what} {p}: its directory")


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any]) -> Path:
    """Call ``write(f)`` on a temporary file next to ``path``, fsync, rename it to ``path``. All or nothing."""
    p = Path(path)
    tmp: str | None = None
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
        os.fchmod(fd, 0o644)  # mkstemp's 0600 is for secrets; these are results
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        tmp = None
    except OSError as exc:
        raise RecordingError(f"{p}: cannot write: {_why(exc)}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    return p


def atomic_json(path: Path, data: Any) -> Path:
    """``data`` as indented JSON, atomically (NaN and numpy scalars as floats)."""
    text = json.dumps(data, indent=2, default=float).encode()
    return atomic_write(path, lambda f: f.write(text))


def remove_partial(path: Path) -> bool:
    """Remove an output that could not be completed; True if something was removed."""
    try:
        Path(path).unlink()
        return True
    except FileNotFoundError:
        return False
    except OSError:
        return False

"""The CAN log formats, chosen by file suffix (python-can's writers and readers underneath)."""

from __future__ import annotations

from pathlib import Path

from hil.errors import LogError

SUPPORTED_SUFFIXES: tuple[str, ...] = (".log", ".asc", ".blf", ".csv", ".mf4")
_BINARY = {".blf", ".mf4"}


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

"""numba's on-disk cache (``@njit(cache=True)``) checks only the source file of the function it caches: a
kernel that inlines a function of another module (the compiled loop calls the plant's ``run_cycle``, which
calls the envelope's ``current_refs``) keeps the old machine code after that other module changed, and a
run silently computes yesterday's physics. :func:`drop_stale_caches` removes every numba cache file of the
packages below when any of their sources changed (size or modification time) since the caches were
written; the next call of each kernel compiles it again and caches it anew.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent
#: the packages whose modules hold numba code that calls across modules
PACKAGES = ("plant", "plant/loads", "control", "compiled")
STAMP = ROOT / "__pycache__" / "numba-sources.stamp"


def _stamp() -> str:
    lines = []
    for package in PACKAGES:
        for src in sorted((ROOT / package).glob("*.py")):
            st = src.stat()
            lines.append(f"{package}/{src.name} {st.st_size} {st.st_mtime_ns}")
    return "\n".join(lines)


def drop_stale_caches() -> bool:
    """Remove the packages' numba cache files if a source changed since they were written; True if it did.
    Never fails the caller: a read-only installation keeps its caches as they are."""
    try:
        now = _stamp()
        if STAMP.exists() and STAMP.read_text(encoding="utf-8") == now:
            return False
        for package in PACKAGES:
            for cached in (ROOT / package / "__pycache__").glob("*.nb[ic]"):
                cached.unlink(missing_ok=True)
        STAMP.parent.mkdir(exist_ok=True)
        tmp = STAMP.with_suffix(".tmp")
        tmp.write_text(now, encoding="utf-8")
        tmp.replace(STAMP)
        return True
    except OSError:
        return False

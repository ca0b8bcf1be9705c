"""Stale numba caches are dropped when a source of the kernel packages changes (hil.jit_cache)."""

from __future__ import annotations

import os

import hil.jit_cache as jc


def test_caches_are_dropped_when_a_source_changes_and_kept_otherwise(tmp_path, monkeypatch):
    monkeypatch.setattr(jc, "ROOT", tmp_path)
    monkeypatch.setattr(jc, "PACKAGES", ("plant", "compiled"))
    monkeypatch.setattr(jc, "STAMP", tmp_path / "__pycache__" / "numba-sources.stamp")
    for package in jc.PACKAGES:
        (tmp_path / package / "__pycache__").mkdir(parents=True)
    source = tmp_path / "plant" / "envelope.py"
    source.write_text("x = 1\n")
    (tmp_path / "compiled" / "loop.py").write_text("y = 2\n")

    def cache_files() -> list[str]:
        return sorted(p.name for p in tmp_path.rglob("*.nb[ic]"))

    def write_caches() -> None:
        (tmp_path / "compiled" / "__pycache__" / "loop.run_lockstep-1.py311.nbi").write_text("i")
        (tmp_path / "compiled" / "__pycache__" / "loop.run_lockstep-1.py311.1.nbc").write_text("c")
        (tmp_path / "compiled" / "__pycache__" / "loop.cpython-311.pyc").write_text("bytecode")

    write_caches()
    assert jc.drop_stale_caches() is True  # no stamp yet: whatever is cached is of unknown sources
    assert cache_files() == [] and (tmp_path / "compiled" / "__pycache__" / "loop.cpython-311.pyc").exists()
    write_caches()
    assert jc.drop_stale_caches() is False and len(cache_files()) == 2  # nothing changed: kept
    st = source.stat()
    os.utime(source, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # the envelope changed
    assert jc.drop_stale_caches() is True and cache_files() == []

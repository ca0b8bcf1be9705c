#!/usr/bin/env python3
"""Benchmark the compiled lock-step path and `hil sweep`: single-run real-time factor and sweep throughput.

Usage: ``python tools/bench_sweep.py [--repeat 21] [--samples 1000] [--parts single,local1,local2,dask2]``

Rows printed (every figure a median of repeats; the load average is printed beside each):

- ``hil sim paper-load-step (CLI, compiled)``: ``hil.cli.main.main(["sim", "paper-load-step", "-c", C])``
  called in this process, stdout discarded, one warm-up call first (numba cache load, config and DBC
  parsing: the process start), then ``--repeat`` timed calls; real-time factor = 2 s / wall time (median,
  p90), and 2 s / this thread's CPU time (median: what a quiet machine's wall time would be).
  Target: >= 500x.
- ``hil sim ... (CLI, Python nodes)``: the same run through the Python nodes, for comparison.
- ``sweep, local engine, W worker(s)``: ``hil sweep paper-load-step -c smc-smdo --vary
  mechanics.inertia_kgm2=±50% --samples N --json`` through the CLI in this process (sampling, runs,
  metrics, verdicts, the summary; without ``--out``: writing the table and drawing the figures is timed
  separately in the last row): simulated seconds (N x 2 s) per wall second, and per CPU second of this
  process and its workers (the cost, whatever the machine's other load). Target: >= 1000 per wall second
  with 2 workers.
- ``sweep outputs``: the same sweep with ``--out`` (Parquet, JSON, figures), the extra wall time.
- ``sweep, dask engine, LocalCluster 2 workers``: the same on a ``distributed.LocalCluster`` of 2 worker
  processes (1 thread each), cluster start-up excluded (a cluster outlives many sweeps).

The VM is shared (2 vCPUs): figures scale with the other engineers' load, so the load average is printed
with every row; take them at a quiet moment.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

SCENARIO = "paper-load-step"
SIM_S = 2.0


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def timed(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def quiet_main(argv: list[str]) -> int:
    from hil.cli.main import main

    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    if rc != 0:
        raise SystemExit(f"bench_sweep: hil {' '.join(argv)} exited {rc}")
    return rc


def single(controller: str, repeat: int, nodes: bool = False) -> tuple[float, float, float]:
    """(median, p90 of the wall time, median of this thread's CPU time) real-time factor of one `hil sim`
    through the CLI."""
    argv = ["sim", SCENARIO, "-c", controller]
    if nodes:
        import hil.compiled

        real = hil.compiled.simulate_or_reason
        hil.compiled.simulate_or_reason = lambda *a, **k: (None, "bench: the nodes")  # every run on the nodes
    try:
        quiet_main(argv)
        cpu: list[float] = []

        def one() -> None:
            c0 = time.thread_time()
            quiet_main(argv)
            cpu.append(time.thread_time() - c0)

        ts = timed(one, repeat)
    finally:
        if nodes:
            hil.compiled.simulate_or_reason = real
    ts.sort()
    return SIM_S / statistics.median(ts), SIM_S / ts[int(0.9 * (len(ts) - 1))], SIM_S / statistics.median(cpu)


def cpu_s() -> float:
    """CPU time of this process and of its reaped children (the local engine's worker processes)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def sweep(samples: int, extra: list[str], repeat: int) -> tuple[float, float]:
    """(median wall time [s], median CPU time [s] of this process and its workers) of one sweep through
    the CLI. The CPU time is what the sweep costs whatever the other engineers' load."""
    argv = ["sweep", SCENARIO, "-c", "smc-smdo", "--vary", "mechanics.inertia_kgm2=±50%", "--seed", "1",
            "--json", "--no-progress", *extra]
    quiet_main([*argv, "--samples", "4"])  # warm-up: workers, caches
    cpu: list[float] = []

    def one() -> None:
        c0 = cpu_s()
        quiet_main([*argv, "--samples", str(samples)])
        cpu.append(cpu_s() - c0)

    return statistics.median(timed(one, repeat)), statistics.median(cpu)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=21, help="timed `hil sim` calls per row (default 21)")
    ap.add_argument("--samples", type=int, default=1000, help="sweep samples (default 1000)")
    ap.add_argument("--sweep-repeat", type=int, default=3, help="timed sweeps per row (default 3)")
    ap.add_argument("--parts", default="single,nodes,local1,local2,dask2,outputs",
                    help="rows to measure (default: single,nodes,local1,local2,dask2,outputs)")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    rows: list[tuple[str, str, str]] = []

    def row(what: str, figure: str) -> None:
        rows.append((what, figure, loadavg()))
        print(f"{what:<52} {figure:>22}   load {rows[-1][2]}", file=sys.stderr, flush=True)

    if "single" in parts:
        for c in ("pi", "smc-smdo"):
            med, p90, cpu = single(c, args.repeat)
            row(f"hil sim {SCENARIO} -c {c} (CLI, compiled)", f"{med:.0f}x (p90 {p90:.0f}x; CPU {cpu:.0f}x)")
    if "nodes" in parts:
        med, p90, cpu = single("smc-smdo", max(5, args.repeat // 3), nodes=True)
        row(f"hil sim {SCENARIO} -c smc-smdo (CLI, Python nodes)", f"{med:.0f}x (p90 {p90:.0f}x; CPU {cpu:.0f}x)")
    for workers in (1, 2):
        if f"local{workers}" in parts:
            wall, cpu = sweep(args.samples, ["--workers", str(workers)], args.sweep_repeat)
            row(f"sweep {args.samples} samples, local engine, {workers} worker(s)",
                f"{args.samples * SIM_S / wall:.0f} sim s/s (per CPU s: {args.samples * SIM_S / cpu:.0f})")
    if "dask2" in parts:
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            wall, _cpu = sweep(args.samples, ["--engine", "dask", "--scheduler", cluster.scheduler_address],
                               args.sweep_repeat)  # the cluster's processes are not this one's children
        row(f"sweep {args.samples} samples, dask LocalCluster 2 workers",
            f"{args.samples * SIM_S / wall:.0f} sim s/s")
    if "outputs" in parts:
        with tempfile.TemporaryDirectory() as tmp:
            plain = sweep(args.samples, ["--workers", "2"], 1)[0]
            written = sweep(args.samples, ["--workers", "2", "--out", tmp], 1)[0]
        row(f"sweep {args.samples} samples: writing --out (Parquet, JSON, figures)",
            f"+{written - plain:.2f} s")
    print("| what | figure | load (1/5/15 min) |\n|---|---|---|")
    for what, figure, load in rows:
        print(f"| {what} | {figure} | {load} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

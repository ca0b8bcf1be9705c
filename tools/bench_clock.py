#!/usr/bin/env python3
"""Benchmark the 1 kHz DeadlineLoop under each keep-awake / RT variant, and print a table.

Usage: ``python tools/bench_clock.py [--seconds 10] [--variants sleep,fifo,...] [--repeat N] [--pair]``

Each variant runs in a fresh child process (so no RT setting leaks from one into the next): ``apply_rt``
with the variant's options (pinned variants on ``--cpu``, default 1), then a ``DeadlineLoop`` at
``--rate-hz`` on ``MonotonicClock`` for ``--seconds``, with a fixed piece of Python arithmetic per cycle
(``--work``, ~20 µs hot) standing in for the controller. With ``--pair`` two such processes run at once with
the same options, as the two daemons do (rows ``/a``, ``/b``; ``--phase-us`` puts b's deadlines that far after
a's, else the phase is random). ``--repeat N`` interleaves N runs of every variant and adds a row of medians.
A warning line names any other user process that runs SCHED_FIFO/RR on the CPU during a run: its figures then
measure that contention too.

Columns: wake lateness p50/p99/p99.9/max in µs; ``>100us``: ticks woken more than 100 µs late; ``misses``:
slots skipped (deadline passed before ``wait()`` was called); ``gap``: longest time between two wakes minus
one period (a stall anywhere, asleep or not); compute p50/p99 of the per-cycle work; ``cpu%``: the loop's own
CPU use (user + sys over wall time), ``spin%``: the keep-awake spinner's; ``steal%``: host steal time of the
loop's CPU (of all CPUs when unpinned) from ``/proc/stat``.

Variants (``RtOptions`` + spin margin):

- ``sleep``: nothing applied, plain ``time.sleep`` (margin 0) -- what a daemon gets by default;
- ``sleep-spin``: nothing applied, sleep + 200 µs spin;
- ``fifo``: SCHED_FIFO 50, cpu1, mlockall, gc frozen, slack 1 ns, sleep + 200 µs spin;
- ``fifo-spinner``: ``fifo`` + the SCHED_IDLE spinner on cpu1;
- ``fifo-dma``: ``fifo`` + ``/dev/cpu_dma_latency`` held at 0;
- ``fifo-spinner-dma``: both;
- ``fifo-spinner-nospin``: ``fifo-spinner`` with margin 0 (plain sleep; the spinner alone).

Measured on the shared 2-vCPU dev VM (Linux 6.18, Python 3.11), 1 kHz, 10 s per run, one loop; medians over
runs, wake lateness in µs (p50 / p99 / p99.9; ``>100``: late ticks of 10 000; ``miss``: skipped slots):

    variant        quieter VM (8 runs each)               loaded VM (3 runs, load 6, others' RT jobs on cpu1)
    sleep          104 / 392 / 2045   >100 6112  miss 64    103 / 3120 / 7143   >100 5373  miss 950
    fifo           0.9 /  73 /  574   >100   66  miss 12    1.4 /  490 / 23886  >100  495  miss 1169
    fifo-spinner   0.6 /  28 /  217   >100   23  miss 80    0.8 /   10 /  129   >100   11  miss 9
    fifo-dma       0.5 /  11 /  440   >100   24  miss 19    1.5 /  376 / 10150  >100  340  miss 880

Runs vary a lot (quieter-VM p99 of fifo-spinner ranged 3–290 µs, of fifo-dma 3–343 µs), and every variant
saw stalls of tens of ms up to 6 s outside the sleep (``gap``; the skipped slots count as misses) while the
host or other work held the vCPU; the two longest (5.5 and 5.9 s) were both in spinner runs. On a quieter VM
the spinner and ``dma_latency`` both cut the p99 and the late count of plain FIFO by ~3x; on a loaded VM only
the spinner held (p99 10 vs 376–490 µs). Hence the default ``RtOptions.keep_awake = "idle-spinner"``
(``dma_latency`` stays off). The spinner's cost is the idle time of its vCPU (``spin%`` 40–77 %), which any
other task preempts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.realtime.clock import DeadlineLoop, MonotonicClock  # noqa: E402
from hil.realtime.rt import RtOptions, apply_rt  # noqa: E402

_NONE = RtOptions(
    fifo_priority=None, cpu=None, mlock=False, gc_mode="default", keep_awake="none", timer_slack_ns=None
)
_FIFO = RtOptions(keep_awake="none")
VARIANTS: dict[str, tuple[RtOptions, float]] = {
    "sleep": (_NONE, 0.0),
    "sleep-spin": (_NONE, 200e-6),
    "fifo": (_FIFO, 200e-6),
    "fifo-spinner": (RtOptions(keep_awake="idle-spinner"), 200e-6),
    "fifo-dma": (RtOptions(keep_awake="none", dma_latency=True), 200e-6),
    "fifo-spinner-dma": (RtOptions(keep_awake="idle-spinner", dma_latency=True), 200e-6),
    "fifo-spinner-nospin": (RtOptions(keep_awake="idle-spinner"), 0.0),
}
DEFAULT_VARIANTS = "sleep,fifo,fifo-spinner,fifo-dma"


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _other_rt_tasks(cpu: int) -> list[str]:
    """User processes (not this one nor a sibling) running SCHED_FIFO/RR that may use ``cpu``: "pid name"."""
    found = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        pid = int(d)
        try:
            with open(f"/proc/{pid}/stat") as f:
                if int(f.read().rsplit(")", 1)[1].split()[1]) == os.getppid():  # a --pair sibling
                    continue
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if not f.read(1):  # kernel thread (irq threads, migration, watchdog)
                    continue
            rt_policy = os.sched_getscheduler(pid) in (os.SCHED_FIFO, os.SCHED_RR)
            if rt_policy and cpu in os.sched_getaffinity(pid):
                with open(f"/proc/{pid}/comm") as f:
                    found.append(f"{pid} {f.read().strip()}")
        except OSError:
            continue
    return found


def _steal_s(cpu: int | None) -> float:
    """Host steal time of ``cpu`` (all CPUs if None) from /proc/stat, in seconds."""
    key = "cpu" if cpu is None else f"cpu{cpu}"
    with open("/proc/stat") as f:
        for line in f:
            parts = line.split()
            if parts and parts[0] == key:
                return int(parts[8]) / os.sysconf("SC_CLK_TCK")
    return 0.0


def _work(n: int) -> float:
    acc = 0.0
    for i in range(n):
        acc += i * 0.5
    return acc


def run_child(
    variant: str,
    seconds: float,
    rate_hz: float,
    work: int,
    spin_yield: bool = False,
    start: float | None = None,
    cpu: int | None = None,
) -> dict[str, object]:
    """Run one variant in this process and return its figures.

    ``start``: the loop's t0 (monotonic); ``cpu``: the CPU for variants that pin (instead of their own).
    """
    opts, margin = VARIANTS[variant]
    if cpu is not None and opts.cpu is not None:
        opts = dataclasses.replace(opts, cpu=cpu)
    report = apply_rt(opts)
    try:
        n = int(seconds * rate_hz)
        spin_pid = report.spinner_pid
        time.sleep(0.2)  # let the spinner start
        period = 1.0 / rate_hz
        if start is not None and time.monotonic() + period > start:  # started late: keep the phase
            start += (int((time.monotonic() - start) / period) + 2) * period
        clock = MonotonicClock(spin_margin_s=margin, spin_yield=spin_yield)
        loop = DeadlineLoop(period, clock, start=start, stats_capacity=n + 16)
        others = set(_other_rt_tasks(opts.cpu)) if opts.cpu is not None else set()
        spin0 = _proc_cpu_s(spin_pid) if spin_pid else 0.0
        steal0 = _steal_s(opts.cpu)
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        w0 = time.monotonic()
        last = None
        gap = 0.0
        for _ in range(n):
            tick = loop.wait()
            if last is not None and tick.woke - last > gap:
                gap = tick.woke - last
            last = tick.woke
            _work(work)
            loop.mark_done()
        wall = time.monotonic() - w0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        spin1 = _proc_cpu_s(spin_pid) if spin_pid else 0.0
        if opts.cpu is not None:
            others |= set(_other_rt_tasks(opts.cpu))
        steal1 = _steal_s(opts.cpu)
    finally:
        report.release()
    lat = loop.lateness
    return {
        "variant": variant,
        "rt": report.summary(),
        "other_rt": sorted(others),
        "lateness": lat.to_dict(),
        "late100": int((lat.samples() > 100.0).sum()),
        "misses": loop.misses,
        "ticks": loop.ticks,
        "gap_us": (gap - loop.period_s) * 1e6,
        "compute": loop.compute.percentiles((50.0, 99.0)),
        "cpu_pct": 100.0 * ((ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)) / wall,
        "spin_pct": 100.0 * (spin1 - spin0) / wall if spin_pid else 0.0,
        "steal_pct": 100.0 * (steal1 - steal0) / wall / (1 if opts.cpu is not None else os.cpu_count() or 1),
    }


def _spawn(variant: str, args: argparse.Namespace, start: float | None) -> subprocess.Popen[str]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", variant]
    cmd += ["--seconds", str(args.seconds), "--rate-hz", str(args.rate_hz), "--work", str(args.work)]
    if args.spin_yield:
        cmd.append("--spin-yield")
    cmd += ["--cpu", str(args.cpu)]
    if start is not None:
        cmd += ["--start", repr(start)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)


def _row(name: str, r: dict[str, object]) -> str:
    lat = r["lateness"]
    comp = r["compute"]
    assert isinstance(lat, dict) and isinstance(comp, (list, tuple))
    return (
        f"{name:<22} {lat['p50']:>7.1f} {lat['p99']:>8.1f} {lat['p99_9']:>8.1f} {lat['max']:>8.0f} "
        f"{r['late100']:>6.0f} {r['misses']:>6.0f} {r['gap_us']:>7.0f} {comp[0]:>6.1f} {comp[1]:>6.1f} "
        f"{r['cpu_pct']:>5.1f} {r['spin_pct']:>5.1f} {r['steal_pct']:>6.1f}"
    )


HEADER = (
    f"{'variant':<22} {'p50':>7} {'p99':>8} {'p99.9':>8} {'max':>8} {'>100us':>6} {'misses':>6} {'gap':>7} "
    f"{'cmp50':>6} {'cmp99':>6} {'cpu%':>5} {'spin%':>5} {'steal%':>6}"
)


def _run_variant(v: str, args: argparse.Namespace) -> list[tuple[str, dict[str, object]]]:
    """Run variant ``v`` once (twice at once with ``--pair``); ``[(row name, figures)]``."""
    out_rows = []
    starts: list[float | None] = [None, None]
    if args.phase_us is not None:  # a common schedule, b shifted by the phase; 2 s for both to start up
        t0 = time.monotonic() + 2.0
        starts = [t0, t0 + args.phase_us * 1e-6]
    procs = [_spawn(v, args, starts[i]) for i in range(2 if args.pair else 1)]
    for tag, p in zip("ab", procs):
        try:
            out, _ = p.communicate(timeout=args.seconds + 60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            print(f"{v}: child {p.pid} timed out", file=sys.stderr)
            continue
        if p.returncode != 0 or not out.strip():
            print(f"{v}: child exited {p.returncode}", file=sys.stderr)
            continue
        out_rows.append((f"{v}/{tag}" if args.pair else v, json.loads(out.strip().splitlines()[-1])))
    return out_rows


def _median(rs: list[dict[str, object]]) -> dict[str, object]:
    """Field-by-field median of several runs' figures (same shape as one run)."""
    def med(get: Callable[[dict[str, Any]], float]) -> float:
        return float(statistics.median(get(r) for r in rs))

    keys = ("late100", "misses", "gap_us", "cpu_pct", "spin_pct", "steal_pct")
    out: dict[str, object] = {k: med(lambda r, k=k: r[k]) for k in keys}
    out["lateness"] = {q: med(lambda r, q=q: r["lateness"][q]) for q in ("p50", "p99", "p99_9", "max")}
    out["compute"] = [med(lambda r, i=i: r["compute"][i]) for i in (0, 1)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--seconds", type=float, default=10.0, help="run time per variant (default 10)")
    ap.add_argument("--variants", default=DEFAULT_VARIANTS, help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--work", type=int, default=500, help="iterations of arithmetic per cycle (~20 us)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per variant, interleaved; then medians")
    ap.add_argument("--pair", action="store_true", help="two loop processes per variant, as the two daemons")
    ap.add_argument("--phase-us", type=float, help="with --pair: b's deadlines this far after a's")
    ap.add_argument("--spin-yield", action="store_true", help="MonotonicClock(spin_yield=True)")
    ap.add_argument("--cpu", type=int, default=1, help="CPU for the pinned variants (default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object per run instead of the table")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--start", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child:
        a = args
        r = run_child(a.child, a.seconds, a.rate_hz, a.work, a.spin_yield, a.start, a.cpu)
        print(json.dumps(r), flush=True)
        return 0

    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        known = ", ".join(VARIANTS)
        print(f"bench_clock: unknown variant(s) {', '.join(unknown)}; known: {known}", file=sys.stderr)
        return 2
    print(f"# {args.rate_hz:.0f} Hz, {args.seconds:g} s per variant, work={args.work}, pair={args.pair}, "
          f"phase_us={args.phase_us}, spin_yield={args.spin_yield}, cpu={args.cpu}; "
          "lateness/gap/compute in us")
    others = _other_rt_tasks(args.cpu)
    if others:
        print(f"# warning: other SCHED_FIFO/RR processes may run on cpu{args.cpu}: {', '.join(others)}")
    if not args.json:
        print(HEADER)
    results: dict[str, list[dict[str, object]]] = {}
    for _ in range(args.repeat):  # interleaved, so a noisy minute of the host hits every variant alike
        for v in names:
            for name, r in _run_variant(v, args):
                results.setdefault(name, []).append(r)
                print(json.dumps(r) if args.json else _row(name, r), flush=True)
                if r["other_rt"] and not args.json:
                    print(f"#   ^ other RT processes on the CPU during this run: {', '.join(r['other_rt'])}")
    if args.repeat > 1 and not args.json:
        print(f"# median of {args.repeat} runs per variant")
        for name, rs in results.items():
            print(_row(name, _median(rs)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Cost of recording in the 1 kHz loop: hil.record.telemetry.Recorder.log and hil.record.canlog.CanLogWriter.write.

  1. free-running: ``log`` with 20 signals for 60 s of sim time (60 000 rows) as fast as possible;
  2. paced: a 1 kHz deadline loop (sleep to 200 µs before the deadline, then spin) for ~10 s, logging one row
     per cycle, after a baseline of the same loop without a recorder (wake lateness with and without);
  3. ``rerun rrd optimize`` on the free-running file (is it cheap enough to run at close?);
  4. CanLogWriter.write for .log and .blf, 3 frames per cycle.

Prints per-call p50/p99/max (µs), the share of the 1 ms budget, the CPU of the background threads, and MB per
simulated minute. Usage: ``.venv/bin/python tools/bench_telemetry.py [--sim-s 60] [--paced-s 10] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from hil.record import telemetry  # noqa: E402
from hil.record.canlog import CanLogWriter  # noqa: E402

SIGNALS = [
    "speed/actual_rpm",
    "speed/reference_rpm",
    "current/iq_a",
    "current/id_a",
    "current/iq_ref_a",
    "current/id_ref_a",
    "torque/electromagnetic_nm",
    "torque/load_nm",
    "observer/d_hat_nm",
    "observer/d_true_nm",
    "observer/sliding",
    "vehicle/speed_kmh",
    "vehicle/grade_pct",
    "inverter/vdc_v",
    "timing/ctrl/lateness_us",
    "timing/ctrl/compute_us",
    "timing/ctrl/round_trip_us",
    "timing/ctrl/frame_age_us",
    "timing/ctrl/misses",
    "e2e/ctrl/errors",
]
assert len(SIGNALS) == 20
BUDGET_US = 1000.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


def rows(n: int, seed: int = 1) -> list[list[float]]:
    """Plausible signals: smooth physics with noise (full float64 mantissas), integer timings, slow states."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    ref = np.where(t % 4 < 2, 3000.0, 1500.0)
    spd = ref + 30 * np.sin(2 * np.pi * 3 * t) + rng.normal(0, 0.5, n)
    iq = 120 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(0, 2, n)
    cols = [
        spd, ref, iq, rng.normal(0, 0.5, n), iq + rng.normal(0, 1, n), np.zeros(n),
        0.87 * iq, np.where(t % 3 < 1.5, 40.0, 0.0), 0.87 * iq + rng.normal(0, 1, n), np.where(t % 3 < 1.5, 40.0, 0.0),
        np.clip(rng.normal(0, 0.3, n), -1, 1), spd * 0.0157, np.full(n, 7.8), 750 + rng.normal(0, 2, n),
        np.round(np.abs(rng.normal(20, 8, n))), np.round(np.abs(rng.normal(35, 5, n))),
        np.round(np.abs(rng.normal(150, 40, n))), np.round(np.abs(rng.normal(60, 20, n))),
        np.floor(t / 7.0), np.zeros(n),
    ]
    return np.column_stack(cols).tolist()


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q))


def stats_line(name: str, us: np.ndarray) -> str:
    return (
        f"{name}: p50 {pct(us, 50):.2f} µs, p99 {pct(us, 99):.2f} µs, max {us.max():.1f} µs "
        f"= {100 * pct(us, 50) / BUDGET_US:.2f} % (p50) / {100 * pct(us, 99) / BUDGET_US:.2f} % (p99) of the 1 ms budget"
    )


def thread_cpu_s(native_id: int) -> float:
    try:
        with open(f"/proc/self/task/{native_id}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except OSError:
        return float("nan")


def free_running(out: Path, sim_s: float, flush: float) -> dict:
    n = int(sim_s * 1000)
    data = rows(n)
    path = out / "free.rrd"
    cost = np.empty(n, dtype=np.int64)
    rec = telemetry.Recorder(signals=SIGNALS, recording_id="bench-free", rrd_path=path, flush_period_s=flush)
    tid = rec._thread.native_id
    p0, m0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
    pc = time.perf_counter_ns
    log = rec.log
    t0 = time.perf_counter()
    for k in range(n):
        a = pc()
        log(k * 1e-3, data[k])
        cost[k] = pc() - a
    loop_s = time.perf_counter() - t0
    bg_thread = thread_cpu_s(tid)
    m1 = time.thread_time()
    c0 = time.perf_counter()
    rec.close()  # sends what the thread has not yet sent, in this thread
    close_s = time.perf_counter() - c0
    close_cpu = time.thread_time() - m1
    other = (time.process_time() - p0) - (time.thread_time() - m0)  # CPU of every thread but this one
    work = other + close_cpu
    size = path.stat().st_size
    us = cost / 1000.0
    print(f"[free-running] {n} rows × 20 signals ({sim_s:.0f} s sim) in {loop_s:.2f} s wall, close {close_s * 1e3:.0f} ms")
    print("  " + stats_line("log()", us))
    print(f"  Rerun work off the loop (conversion, send, encode, write): {work:.2f} s CPU = {1e6 * work / n:.1f} µs "
          f"per row (recorder thread {bg_thread:.2f} s before close, close {close_cpu:.2f} s, Rust threads the rest)")
    print(f"  file {size / 1e6:.2f} MB = {size / 1e6 / (sim_s / 60):.2f} MB per simulated minute "
          f"(buffers of {rec._cap} rows: the loop outran the {flush} s flush)")
    ok, msg = telemetry.verify_recording(path)
    print(f"  verify: {ok} ({msg})")
    return {"path": path, "size": size, "us": us}


def paced_loop(seconds: float, work, period: float = 1e-3, spin_s: float = 200e-6) -> np.ndarray:
    """1 kHz deadline loop: sleep to deadline - spin_s, then spin; calls work(k). Returns lateness in µs."""
    n = int(seconds / period)
    late = np.empty(n)
    now = time.perf_counter
    t0 = now() + 0.01
    for k in range(n):
        d = t0 + k * period
        rest = d - spin_s - now()
        if rest > 0:
            time.sleep(rest)
        while now() < d:
            pass
        late[k] = (now() - d) * 1e6
        work(k)
    return late


def paced(out: Path, seconds: float, flush: float) -> dict:
    n = int(seconds * 1000)
    data = rows(n, seed=2)
    base = paced_loop(min(seconds, 5.0), lambda k: None)
    path = out / "paced.rrd"
    rec = telemetry.Recorder(signals=SIGNALS, recording_id="bench-paced", rrd_path=path, flush_period_s=flush)
    tid = rec._thread.native_id
    cost = np.empty(n, dtype=np.int64)
    pc = time.perf_counter_ns
    tc = time.thread_time_ns  # CPU time of this thread: immune to being preempted by other processes
    log = rec.log

    def work(k: int) -> None:
        clock = pc if k % 2 == 0 else tc  # even cycles: wall time per call, odd cycles: CPU time per call
        a = clock()
        log(k * 1e-3, data[k])
        cost[k] = clock() - a

    p0, m0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
    late = paced_loop(seconds, work)
    wall = time.perf_counter() - w0
    other_cpu = (time.process_time() - p0) - (time.thread_time() - m0)
    bg_thread = thread_cpu_s(tid)
    rec.close()
    size = path.stat().st_size
    us = cost / 1000.0
    print(f"[paced 1 kHz] {n} cycles ({seconds:.0f} s), flush every {flush} s")
    print("  " + stats_line("log() wall", us[0::2]))
    print("  " + stats_line("log() CPU ", us[1::2]))
    print(f"  background CPU: recorder thread {bg_thread:.2f} s = {100 * bg_thread / wall:.2f} % of a core; "
          f"all non-loop threads {100 * other_cpu / wall:.2f} % of a core")
    for name, lt in (("without recorder", base), ("with recorder", late)):
        print(f"  wake lateness {name}: p50 {pct(lt, 50):.0f} µs, p99 {pct(lt, 99):.0f} µs, max {lt.max():.0f} µs, "
              f">500 µs late: {int((lt > 500).sum())} of {len(lt)}")
    print(f"  file {size / 1e6:.2f} MB = {size / 1e6 / (seconds / 60):.2f} MB per minute at 1 kHz")
    return {"path": path, "size": size, "us": us[0::2]}


def optimize(free: dict, out: Path, sim_s: float) -> None:
    dst = out / "free-opt.rrd"
    t0 = time.perf_counter()
    telemetry.optimize_recording(free["path"], dst)
    dt = time.perf_counter() - t0
    size = dst.stat().st_size
    print(f"[rrd optimize] {free['size'] / 1e6:.2f} MB → {size / 1e6:.2f} MB "
          f"({size / 1e6 / (sim_s / 60):.2f} MB/min) in {dt:.2f} s")


def canlog_bench(out: Path, cycles: int) -> None:
    msgs = [
        can.Message(arbitration_id=0x100 + j, is_extended_id=False, data=bytes(range(j, j + 8)), is_rx=False)
        for j in range(3)
    ]
    for suffix in (".log", ".blf"):
        path = out / f"bus{suffix}"
        w = CanLogWriter(path)
        tid = w._thread.native_id
        cost = np.empty(cycles * 3, dtype=np.int64)
        pc = time.perf_counter_ns
        t0 = time.perf_counter()
        i = 0
        for k in range(cycles):
            ts = 1.7e9 + k * 1e-3
            for m in msgs:
                m.timestamp = ts
                a = pc()
                w.write(m)
                cost[i] = pc() - a
                i += 1
            if k % 10 == 9:
                time.sleep(0.005)  # ~ real time on average: the writer thread does the file work
        loop_s = time.perf_counter() - t0
        bg = thread_cpu_s(tid)
        c0 = time.perf_counter()
        w.close()
        close_s = time.perf_counter() - c0
        us = cost / 1000.0
        print(f"[canlog {suffix}] {cycles * 3} frames: write() p50 {pct(us, 50):.2f} µs, p99 {pct(us, 99):.2f} µs, "
              f"max {us.max():.1f} µs; writer thread {1e6 * bg / (cycles * 3):.1f} µs CPU per frame "
              f"(loop {loop_s:.2f} s, close {close_s * 1e3:.0f} ms), {path.stat().st_size / 1e6 / (cycles / 60000):.2f} "
              f"MB per minute at 3 frames/ms; error={w.error}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=60.0, help="sim seconds for the free-running case")
    ap.add_argument("--paced-s", type=float, default=10.0, help="seconds of the paced 1 kHz loop")
    ap.add_argument("--flush", type=float, default=0.5, help="flush_period_s")
    ap.add_argument("--out", type=Path, default=None, help="keep the files here (default: a temp dir)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(f"rerun-sdk {telemetry.rr.__version__}, python {sys.version.split()[0]}, {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.1f} (timings are noisy when others run), "
              f"switch interval {sys.getswitchinterval() * 1e3:.0f} ms")
        free = free_running(out, args.sim_s, args.flush)
        paced(out, args.paced_s, args.flush)
        optimize(free, out, args.sim_s)
        canlog_bench(out, cycles=6000)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Real-time benchmark of the closed loop: hil-plant + hil-ctrl (smc-smdo) over the bus, per RT variant.

Usage::

    python tools/bench_rt.py [--seconds 60] [--repeat 1] [--variants no-rt,rt-no-keep-awake,rt]
                             [--rrd | --no-rrd] [--keep DIR] [--json-only] [--strict]

``--variants`` is a comma list; ``NAME:SECONDS`` overrides ``--seconds`` for one variant (e.g.
``no-rt,rt,rt-no-keep-awake:20,rt-dma:20``). Variants (the daemons' own options, both daemons alike):

- ``no-rt``: ``--no-rt`` (no SCHED_FIFO, no pinning, no mlockall, no keep-awake);
- ``rt-no-keep-awake``: the RT set-up with ``--keep-awake none``;
- ``rt``: the full RT set-up as ``hil run`` applies it (SCHED_FIFO 50, both on the highest CPU, mlockall,
  gc frozen, timer slack 1 ns, SCHED_IDLE spinner);
- ``rt-dma``: ``rt`` plus ``--dma-latency``;
- ``rt-split``: ``rt`` with hil-ctrl on cpu0 instead (each daemon with its own spinner; diagnostic only);
- ``rt-ctrl-below``: ``rt`` with hil-ctrl at SCHED_FIFO 49, below the plant (diagnostic: the controller then
  never runs inside the plant's cycle, which sends its frames last);
- ``rt-cpu0``, ``rt-cpu0-ctrl-below``: ``rt`` / ``rt-ctrl-below`` with both daemons on cpu0 (diagnostic: away
  from other runs' real-time daemons, which default to the highest CPU too).

Every run goes through :func:`hil.app.runner.run` with ``bus="auto"`` (a private network namespace with
udp_multicast on this kernel, vcan0 where it exists), exactly as ``hil run`` does, recording to Rerun unless
``--no-rrd``. The scenario is written on the fly: ``paper-load-step`` stretched to ``--seconds`` (speed step
to 3000 rpm at t = 0, the load alternating 0 / 40 N*m every ``--load-period`` s from t = 1 s). Repeats are
interleaved (A B C A B C ...) so a slow host minute does not land on one variant only.

Figures per run (µs; cells are p50/p99/p99.9/max):

- ``wake``: the plant's wake lateness at each 1 ms deadline (plant stat ``loop_lateness_us``);
- ``round trip``: plant sends INV_Feedback -> the plant handles the MCU_CurrentCmd echoing it (plant stat
  ``round_trip_us``, the figure the target is checked on). The plant listens until ``rx_margin_s`` (400 µs)
  before its next deadline; a reply that lands later is handled at the start of the next cycle and counts
  ~1 ms or more here, though it is still in time for that cycle;
- ``at socket``: the same round trip to the moment the reply lands in the plant's socket (the kernel's
  receive stamp in the CAN log), matched by FbEcho: what the bus and hil-ctrl take, without the plant's own
  wait to look;
- ``ctrl late``: the feedback lands in hil-ctrl's socket (its kernel receive stamp, = the plant's send on
  loopback) -> hil-ctrl starts handling it (ctrl stat ``loop_lateness_us``);
- ``misses``: ``plant/ctrl``: 1 ms slots the plant skipped, and 10 ms MCU_Status slots hil-ctrl skipped
  *while the plant was cycling* (counted from the gaps in the CAN log). hil-ctrl's own ``status_misses``
  also counts its start-up and wind-down, when the plant, at the same FIFO priority on the same CPU, sets
  itself up or writes its outputs; that total is in the JSON as ``ctrl_status_misses_total``;
- ``stale %``: cycles without a fresh command when the plant advanced = ``stale_command_cycles / cycles``;
- ``bus %``: ``bus_load_pct`` (worst-case frame times of both nodes at the DBC's bit rates over the simulated time);
- ``cmp``: plant / ctrl per-cycle compute p50/p99 (wall, wake -> done), ``plant CPU``: the plant thread's
  CPU time in that window (``time.thread_time``: without hil-ctrl's preemption), ``steal %``: host steal time on the loop's
  CPU during the run (``/proc/stat``), the VM pauses that set the tail;
- ``other CPU %``: CPU used during the run by anything that is not this run (all CPUs' busy time minus the
  CPU of this process and its reaped descendants: daemons, recorders, spinners), in % of one CPU. Other work
  on this 2-vCPU VM (tests, sims, another benchmark) shows up here and in the tails; a figure above ~10 %
  means the run did not measure the rig alone. Before each run the tool waits (``--wait-quiet``, default up
  to 60 s) for a second with the machine below ``--quiet-pct`` (15 %) of a CPU busy. ``foreign RT``: how
  many SCHED_FIFO/RR user processes outside this run were seen during it (sampled every second; another
  ``hil run`` or an integration test competes with the daemons at the same priority on the same CPU, and
  RT throttling then pauses all of them). Runs with other CPU or foreign RT tasks are not representative.

With ``--repeat R`` each cell is the median over the R runs of that figure, and a spread table gives
min-max over the runs. Acceptance targets, checked on the ``rt`` variant (median over repeats; the worst
repeat is printed too): p99 wake lateness <= 100 µs and issue 10 item 7's: p99 plant compute <= 150 µs,
<= 10 plant deadline misses and <= 5 cycles without a fresh command per 100 000 cycles, p99 round trip
<= 250 µs. ``--strict`` exits 1 when a target is missed. The plant compute is wall time from wake to done:
on the shared CPU it holds hil-ctrl's handling of the feedback (hil-ctrl preempts at a higher priority);
``plant CPU`` is the plant thread's own CPU time in the same window (``compute_cpu_us``).

Output: a markdown table, the spread table (R > 1), the PASS/FAIL lines, and one JSON line per variant
(``{"variant", "seconds", "runs", "median", "spread", "per_run"}``; ``spread`` only when R > 1). With
``--keep DIR`` each run's figures are also in ``DIR/<variant>-<i>/bench_rt.json``.

Measured (2-vCPU dev VM, Linux 6.18, udp_multicast in a netns, recording on; ``--seconds 60 --repeat 2
--variants rt,no-rt,rt-no-keep-awake,rt-dma:30,rt-split:30``; every run quiet: other CPU <= 1 %, no
foreign RT task; median of 2, µs)::

    variant           wake p50/p99/p99.9/max  round trip p50/p99/p99.9/max  at socket p99  misses  stale %
    rt                1/57/221/1905           286/933/1262/6120             559            588/0   0.029
    no-rt             1/51/569/5282           341/1046/2162/9601            699            916/3   0.502
    rt-no-keep-awake  1/84/606/5355           467/1235/2254/8993            783            2816/2  0.381
    rt-dma (30 s)     1/115/356/17995         381/1008/1722/5241            606            586/4   0.078
    rt-split (30 s)   1/17/139/3299           233/768/1716/4566             372            84/0    0.200

Targets on ``rt``: wake p99 57 <= 100 PASS; round trip p99 933 > 500 FAIL; stale 0.029 % <= 0.1 % PASS.

Where the round trip goes (20 s profiled run, ``rt``; per cycle p50/p99): the plant's work after sending
INV_Feedback 71/276 (advance + record; on k % 10 == 5 also INV_Status, SIM_GroundTruth, INV_Timing), plant
done -> hil-ctrl starts 75/540 (the plant drops its own echoed frames, blocks; the ctrl's recv + unpack),
hil-ctrl's handling 83/283, ctrl sent -> plant handled 94/474 (the ctrl's own echo and bookkeeping before
it blocks, then the plant's recv + decode). Both daemons share cpu1 at the same SCHED_FIFO priority, so
all of this is serial. Cycles with extra frames are the slow ones: k % 10 == 0 (VCU_SpeedRequest before
the feedback, and hil-ctrl's own 10 ms status tick, which lands right after the feedback because the plant
starts its clock on the ctrl's MCU_Status) p50 563 / p99 1194, k % 10 == 5 p50 547 / p99 1165, other cycles
p50 329 / p99 968; 124 of the worst 185 cycles (1 %) are k % 10 in (0, 5). Per call inside the loop
(p50/p99): encode 15/50, bus.send 13/50, RxTracker.on_frame 13/124, a recv with a frame 15/114, recv(timeout)
overshoot 30/215; CPU per cycle ~500 µs for hil-plant (200 of them the pre-deadline spin) and ~200 µs for
hil-ctrl, so cpu1 is ~70 % busy at FIFO. The "round trip" tail is doubled by the plant not listening in
the last 400 µs of a cycle (``rx_margin_s``): the same replies land in its socket with p99 559 µs.
Slot misses (~1 % of cycles) are entries into ``wait()`` after the deadline (352 of 438 in the profiled run,
74 µs late p50): hil-ctrl, at the same priority, still runs when the plant's recv times out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.config import load_scenario  # noqa: E402
from hil.errors import HilError  # noqa: E402
from hil.app.runner import RunOptions, run  # noqa: E402

VARIANTS: dict[str, dict[str, Any]] = {
    "no-rt": {"rt": False},
    "rt-no-keep-awake": {"extra": ("--keep-awake", "none")},
    "rt": {},
    "rt-dma": {"extra": ("--dma-latency",)},
    "rt-split": {"ctrl_extra": ("--cpu", "0")},
    "rt-ctrl-below": {"ctrl_extra": ("--fifo-priority", "49")},
    "rt-cpu0": {"extra": ("--cpu", "0")},
    "rt-cpu0-ctrl-below": {"extra": ("--cpu", "0"), "ctrl_extra": ("--fifo-priority", "49")},
}
DEFAULT_VARIANTS = "no-rt,rt-no-keep-awake,rt"
TARGET_VARIANT = "rt"
TARGETS = (  # (label, figure key, limit, unit): issue 10, item 7 (and the wake lateness of issue 6)
    ("p99 wake lateness", "wake_p99", 100.0, "us"),
    ("p99 plant compute (wake -> done, wall)", "pcmp_p99", 150.0, "us"),
    ("plant deadline misses", "plant_misses_per_100k", 10.0, "per 100 000 cycles"),
    ("cycles without a fresh command", "stale_per_100k", 5.0, "per 100 000 cycles"),
    ("p99 round trip", "rt_p99", 250.0, "us"),
)
PCTS = ("p50", "p99", "p99_9", "max")
MCU_STATUS_ID = 0x210
INV_FEEDBACK_ID = 0x060
STATUS_PERIOD_S = 0.010
_LOG_LINE = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#")


# ------------------------------------------------------------------------------------------ scenario
def write_scenario(path: Path, seconds: float, load_period_s: float, load_nm: float) -> Path:
    """A paper-load-step-like scenario of ``seconds``: 3000 rpm from t = 0, load 0 <-> ``load_nm`` steps."""
    steps = []
    t, on = 1.0, True
    while t < seconds:
        steps.append(f"  - {{t: {t:.3f}, nm: {load_nm if on else 0.0:g}}}")
        t += load_period_s
        on = not on
    name = f"bench-load-step-{seconds:g}s"
    text = "\n".join([
        f"name: {name}",
        f"description: bench_rt, paper-load-step stretched to {seconds:g} s, {load_nm:g} N*m load steps "
        f"every {load_period_s:g} s",
        f"duration_s: {seconds:g}",
        "load: bench",
        "speed_ref:",
        "  - {t: 0.0, rpm: 3000}",
        "load_torque:" if steps else "load_torque: []",
        *steps,
        "metrics: {speed_step_t: 0.0, load_step_t: 1.0, observer_t: 1.0}",
        "",
    ])
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------------------ measuring
def _steal_ticks(cpu: str = "cpu") -> tuple[int, int]:
    """(steal, total) jiffies of ``cpu`` (``cpu`` = all) from /proc/stat."""
    with open("/proc/stat") as f:
        for line in f:
            parts = line.split()
            if parts and parts[0] == cpu:
                vals = [int(x) for x in parts[1:]]
                return vals[7], sum(vals[:8])
    return 0, 0


def _busy_ticks() -> int:
    """Non-idle jiffies of all CPUs (user..softirq, no iowait/steal/guest) from /proc/stat."""
    with open("/proc/stat") as f:
        parts = f.readline().split()
    user, nice, system, _idle, _iowait, irq, softirq = (int(x) for x in parts[1:8])
    return user + nice + system + irq + softirq


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    me = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime + me.ru_utime + me.ru_stime


def wait_quiet(max_wait_s: float, limit_pct: float, say: Any) -> float:
    """Wait (at most ``max_wait_s``) for 1 s below ``limit_pct`` of one CPU busy and no foreign RT task.

    Returns the last 1 s figure (so a busy start can be flagged)."""
    hz = os.sysconf("SC_CLK_TCK")
    end = time.monotonic() + max_wait_s
    told = False
    while True:
        b0 = _busy_ticks()
        time.sleep(1.0)
        pct = 100.0 * (_busy_ticks() - b0) / hz
        rt = foreign_rt_tasks()
        if (pct <= limit_pct and not rt) or time.monotonic() >= end:
            return pct
        if not told:
            say(f"  waiting up to {max_wait_s:g} s for a quiet machine (now {pct:.0f} % of a CPU busy"
                + (f", foreign RT tasks {', '.join(sorted(rt))}" if rt else "") + ")")
            told = True


def foreign_rt_tasks() -> set[str]:
    """User-space SCHED_FIFO/RR processes that are not descendants of this process ("pid:comm")."""
    procs: dict[int, tuple[int, int, str]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                raw = f.read()
        except OSError:
            continue
        comm = raw[raw.find("(") + 1:raw.rfind(")")]
        fields = raw[raw.rfind(")") + 2:].split()
        procs[int(d)] = (int(fields[1]), int(fields[38]), comm)  # ppid, policy
    me = os.getpid()
    found = set()
    for pid, (ppid, policy, comm) in procs.items():
        if policy not in (1, 2) or pid == 2 or ppid == 2:  # SCHED_FIFO, SCHED_RR; skip kernel threads
            continue
        a, ours = pid, False
        for _ in range(64):
            if a == me:
                ours = True
                break
            if a not in procs or a <= 1:
                break
            a = procs[a][0]
        if not ours:
            found.add(f"{pid}:{comm}")
    return found


class ForeignWatch:
    """Samples foreign RT tasks once a second in a thread while a run is going (the run blocks the caller)."""

    def __init__(self) -> None:
        self.seen: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-rt-watch", daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self.seen |= foreign_rt_tasks()
            except Exception:  # noqa: BLE001 - a diagnostic only
                pass

    def __enter__(self) -> ForeignWatch:
        self.seen |= foreign_rt_tasks()
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def analyse_can_log(can_log: Path) -> dict[str, float]:
    """From the plant's CAN log: hil-ctrl's skipped MCU_Status slots while the plant was cycling (first to
    last INV_Feedback), and the round trip at the plant's socket: INV_Feedback sent (its log stamp is the
    send time) -> the MCU_CurrentCmd echoing its counter arrives (its log stamp: the kernel receive stamp)."""
    import can

    from hil.canbus.codec import DEFAULT_DBC, Codec

    codec = Codec(DEFAULT_DBC)
    cmd_id = codec.frame_id("MCU_CurrentCmd")
    status: list[float] = []
    fb_first = fb_last = None
    pending: dict[int, float] = {}
    rts: list[float] = []
    try:
        with open(can_log) as f:
            for line in f:
                m = _LOG_LINE.match(line)
                if not m:
                    continue
                fid = int(m.group(2), 16)
                t = float(m.group(1))
                if fid == MCU_STATUS_ID:
                    status.append(t)
                    continue
                if fid not in (INV_FEEDBACK_ID, cmd_id):
                    continue
                data = bytes.fromhex(line.split("#", 1)[1].split()[0])
                frame = can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=False)
                d = codec.decode(frame)
                if d is None or not d.dlc_ok:
                    continue
                if fid == INV_FEEDBACK_ID:
                    if fb_first is None:
                        fb_first = t
                    fb_last = t
                    if d.counter is not None:
                        pending[d.counter] = t
                else:
                    sent = pending.pop(int(d.values.get("CurrentCmd_FbEcho", -1)), None)
                    if sent is not None:
                        rts.append((t - sent) * 1e6)
    except OSError:
        return {}
    out: dict[str, float] = {}
    if fb_first is not None and fb_last is not None:
        ts = [t for t in status if fb_first <= t <= fb_last]
        missed = 0
        for a, b in zip(ts, ts[1:]):
            slots = int((b - a) / STATUS_PERIOD_S + 0.5)  # 1 = on time; n = n - 1 slots skipped
            missed += max(0, slots - 1)
        out["ctrl_misses"] = missed
    if rts:
        import numpy as np

        arr = np.asarray(rts)
        for p, q in zip(PCTS, (50.0, 99.0, 99.9, 100.0)):
            out[f"sock_{p}"] = float(np.percentile(arr, q))
    return out


def _figures(result: dict[str, Any], out: Path, steal: float, wall: float) -> dict[str, Any]:
    timing = result["timing"]
    pstats = json.loads((out / "plant.json").read_text())
    cstats = json.loads((out / "ctrl.json").read_text()) if (out / "ctrl.json").exists() else {}
    fig: dict[str, Any] = {}
    for key, src in (("wake", "loop_lateness_us"), ("rt", "round_trip_us"), ("ctrl", "ctrl_lateness_us")):
        for p in PCTS:
            v = (timing.get(src) or {}).get(p)
            fig[f"{key}_{p}"] = math.nan if v is None else float(v)
    for key, st in (("pcmp", pstats.get("compute_us")), ("ccmp", cstats.get("compute_us"))):
        for p in ("p50", "p99"):
            fig[f"{key}_{p}"] = float((st or {}).get(p, math.nan))
    cycles = int(timing.get("cycles") or 0)
    stale = int(timing.get("stale_command_cycles") or 0)
    fig["cycles"] = cycles
    fig["stale"] = stale
    fig["stale_pct"] = 100.0 * stale / cycles if cycles else math.nan
    fig["plant_misses"] = int(pstats.get("deadline_misses", 0))
    fig["plant_misses_per_100k"] = 1e5 * fig["plant_misses"] / cycles if cycles else math.nan
    fig["stale_per_100k"] = 1e5 * stale / cycles if cycles else math.nan
    cpu = pstats.get("compute_cpu_us") or {}
    fig["pcpu_p50"], fig["pcpu_p99"] = (float(cpu.get(p, math.nan)) for p in ("p50", "p99"))
    log = analyse_can_log(out / "bus.log")
    fig["ctrl_misses"] = log.get("ctrl_misses", math.nan)
    for p in PCTS:
        fig[f"sock_{p}"] = log.get(f"sock_{p}", math.nan)
    fig["ctrl_status_misses_total"] = int(cstats.get("status_misses", 0))
    fig["bus_pct"] = float(timing.get("bus_load_pct") or math.nan)
    fig["steal_pct"] = steal
    fig["wall_s"] = wall
    fig["rt_plant"] = (result.get("rt") or {}).get("plant")
    fig["rt_ctrl"] = (result.get("rt") or {}).get("ctrl")
    return fig


def run_variant(name: str, args: argparse.Namespace, scen_path: Path, out: Path) -> dict[str, Any]:
    spec = VARIANTS[name]
    extra = tuple(spec.get("extra", ()))
    opts = RunOptions(
        scenario=load_scenario(scen_path), scenario_arg=str(scen_path), controller=args.controller,
        bus=args.bus, out=out, rt=spec.get("rt", True), rrd=args.rrd, quiet=True, fd=args.fd,
        extra_plant_args=extra + tuple(spec.get("plant_extra", ())),
        extra_ctrl_args=extra + tuple(spec.get("ctrl_extra", ())),
    )
    cpu = f"cpu{(os.cpu_count() or 1) - 1}"
    s0 = _steal_ticks(cpu)
    b0, c0 = _busy_ticks(), _children_cpu_s()
    t0 = time.monotonic()
    with ForeignWatch() as watch:
        result = run(opts)
    wall = time.monotonic() - t0
    s1 = _steal_ticks(cpu)
    steal = 100.0 * (s1[0] - s0[0]) / max(1, s1[1] - s0[1])
    fig = _figures(result, out, steal, wall)
    # CPU used by anything but this run (its daemons, recorders and spinners are our reaped descendants)
    busy_s = (_busy_ticks() - b0) / os.sysconf("SC_CLK_TCK")
    fig["other_cpu_pct"] = max(0.0, 100.0 * (busy_s - (_children_cpu_s() - c0)) / wall)
    fig["load1"] = os.getloadavg()[0]
    fig["foreign_rt_tasks"] = len(watch.seen)
    fig["foreign_rt"] = sorted(watch.seen)
    return fig


# ------------------------------------------------------------------------------------------ reporting
def _median(vals: list[float]) -> float:
    vals = [v for v in vals if isinstance(v, (int, float)) and not math.isnan(v)]
    return statistics.median(vals) if vals else math.nan


def _spread(vals: list[float]) -> tuple[float, float]:
    vals = [v for v in vals if isinstance(v, (int, float)) and not math.isnan(v)]
    return (min(vals), max(vals)) if vals else (math.nan, math.nan)


def _f(v: float, nd: int = 0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{nd}f}"


def _cell(m: dict[str, float], key: str) -> str:
    return "/".join(_f(m[f"{key}_{p}"]) for p in PCTS)


def summarise(runs: list[dict[str, Any]]) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    keys = [k for k, v in runs[0].items() if isinstance(v, (int, float))]
    med = {k: _median([r[k] for r in runs]) for k in keys}
    spr = {k: _spread([r[k] for r in runs]) for k in keys}
    return med, spr


HEAD = ("| variant | s × runs | wake p50/p99/p99.9/max | round trip p50/p99/p99.9/max | "
        "at socket p50/p99/p99.9/max | "
        "ctrl late p50/p99/p99.9/max | misses plant/ctrl | stale % | bus % | cmp plant/ctrl p50/p99 | "
        "plant CPU p50/p99 | "
        "steal % | other CPU % · foreign RT |")
SEP = "|" + "---|" * 13


def table_row(name: str, seconds: float, n: int, m: dict[str, float]) -> str:
    return (f"| {name} | {seconds:g} × {n} | {_cell(m, 'wake')} | {_cell(m, 'rt')} | {_cell(m, 'sock')} | "
            f"{_cell(m, 'ctrl')} | "
            f"{_f(m['plant_misses'])}/{_f(m['ctrl_misses'])} | {_f(m['stale_pct'], 3)} | "
            f"{_f(m['bus_pct'], 1)} | "
            f"{_f(m['pcmp_p50'])}/{_f(m['pcmp_p99'])} · {_f(m['ccmp_p50'])}/{_f(m['ccmp_p99'])} | "
            f"{_f(m['pcpu_p50'])}/{_f(m['pcpu_p99'])} | "
            f"{_f(m['steal_pct'], 2)} | {_f(m['other_cpu_pct'])} · {_f(m['foreign_rt_tasks'])} |")


SPREAD_KEYS = (("wake_p99", 0), ("wake_max", 0), ("rt_p99", 0), ("rt_max", 0), ("sock_p99", 0),
               ("ctrl_p99", 0),
               ("plant_misses", 0), ("ctrl_misses", 0), ("stale_pct", 3))


def spread_row(name: str, s: dict[str, tuple[float, float]]) -> str:
    cells = (f"{_f(s[k][0], nd)}–{_f(s[k][1], nd)}" for k, nd in SPREAD_KEYS)
    return "| " + name + " | " + " | ".join(cells) + " |"


def _jsonable(x: Any) -> Any:
    if isinstance(x, float):
        return None if math.isnan(x) else round(x, 3)
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def check_targets(results: dict[str, list[dict[str, Any]]]) -> tuple[list[str], bool]:
    runs = results.get(TARGET_VARIANT)
    if not runs:
        return [f"targets: not checked (variant {TARGET_VARIANT!r} was not run)"], True
    med, spr = summarise(runs)
    lines, ok = [], True
    for label, key, limit, unit in TARGETS:
        v, worst = med[key], spr[key][1]
        passed = not math.isnan(v) and v <= limit
        ok &= passed
        nd = 3 if unit == "%" else (1 if "per" in unit else 0)
        lines.append(f"{'PASS' if passed else 'FAIL'}  {label} <= {limit:g} {unit}: {_f(v, nd)} {unit} "
                     f"(median of {len(runs)}; worst run {_f(worst, nd)})")
    return lines, ok


# ------------------------------------------------------------------------------------------ main
def parse_variants(text: str, default_s: float) -> list[tuple[str, float]]:
    out = []
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        name, _, secs = item.partition(":")
        if name not in VARIANTS:
            raise SystemExit(f"bench_rt: unknown variant {name!r}; known: {', '.join(VARIANTS)}")
        out.append((name, float(secs) if secs else default_s))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="scenario length per run (default 60)")
    ap.add_argument("--repeat", type=int, default=1, metavar="R", help="runs per variant (default 1)")
    ap.add_argument("--variants", default=DEFAULT_VARIANTS,
                    help=f"comma list of NAME[:SECONDS] from {', '.join(VARIANTS)} "
                         f"(default {DEFAULT_VARIANTS})")
    ap.add_argument("--rrd", action=argparse.BooleanOptionalAction, default=True,
                    help="record to Rerun as `hil run` does (default: on)")
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                    help="the CAN FD profile (dbc/hil_ev_fd.dbc; default: classical, or $HIL_CAN_FD=1)")
    ap.add_argument("--bus", default="auto",
                    help="bus spec (default auto: vcan0, else udp_multicast in a private netns)")
    ap.add_argument("--load-period", type=float, default=3.0, metavar="S", help="seconds between load steps")
    ap.add_argument("--load-nm", type=float, default=40.0)
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run's outputs under DIR (default: a temporary directory, removed)")
    ap.add_argument("--wait-quiet", type=float, default=60.0, metavar="S",
                    help="before each run, wait up to S s for 1 s with the machine below --quiet-pct busy "
                         "(0: do not wait; default 60)")
    ap.add_argument("--quiet-pct", type=float, default=15.0, metavar="PCT",
                    help="'quiet' = at most this %% of one CPU busy (default 15)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON lines")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.repeat < 1:
        ap.error("--seconds must be > 0 and --repeat >= 1")
    plan = parse_variants(args.variants, args.seconds)
    base = args.keep or Path(tempfile.mkdtemp(prefix="bench_rt-"))
    base.mkdir(parents=True, exist_ok=True)
    say = (lambda s: None) if args.json_only else (lambda s: print(f"# {s}", file=sys.stderr, flush=True))

    results: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in plan}
    seconds_of = dict(plan)
    errors: list[str] = []
    try:
        for i in range(args.repeat):
            for name, secs in plan:
                scen = write_scenario(base / f"scenario-{secs:g}s.yaml", secs, args.load_period, args.load_nm)
                out = base / f"{name}-{i}"
                say(f"run {i + 1}/{args.repeat} {name}: {secs:g} s, "
                    f"rrd {'on' if args.rrd else 'off'} -> {out}")
                quiet = wait_quiet(args.wait_quiet, args.quiet_pct, say) if args.wait_quiet > 0 else math.nan
                try:
                    fig = run_variant(name, args, scen, out)
                except HilError as exc:
                    errors.append(f"{name} run {i + 1}: {exc}")
                    say(f"  failed: {exc}")
                    continue
                fig["busy_before_pct"] = quiet
                results[name].append(fig)
                if args.keep is not None:
                    (out / "bench_rt.json").write_text(json.dumps(_jsonable(fig)))
                say(f"  wake p99 {_f(fig['wake_p99'])} us, round trip p99 {_f(fig['rt_p99'])} us, "
                    f"stale {_f(fig['stale_pct'], 3)} %, wall {fig['wall_s']:.1f} s, "
                    f"other CPU {_f(fig['other_cpu_pct'])} %"
                    + (f", FOREIGN RT TASKS {', '.join(fig['foreign_rt'])}" if fig["foreign_rt"] else ""))
                if args.keep is None:
                    shutil.rmtree(out, ignore_errors=True)
                time.sleep(1.0)  # let the previous run's processes and spinners go
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)

    done = [(n, results[n]) for n, _ in plan if results[n]]
    if not args.json_only:
        rt_plant = next((r[0]["rt_plant"] for n, r in done if n == TARGET_VARIANT), None)
        print(f"\nbench_rt: {args.controller}, load steps {args.load_nm:g} N·m "
              f"every {args.load_period:g} s, "
              f"recording {'on' if args.rrd else 'off'}, {os.cpu_count()} CPUs; µs unless marked"
              + (f"; {rt_plant}" if rt_plant else ""))
        print()
        print(HEAD)
        print(SEP)
        for name, runs in done:
            med, _ = summarise(runs)
            print(table_row(name, seconds_of[name], len(runs), med))
        if args.repeat > 1:
            print("\nspread over runs (min–max):\n")
            print("| variant | " + " | ".join(k for k, _ in SPREAD_KEYS) + " |")
            print("|" + "---|" * (len(SPREAD_KEYS) + 1))
            for name, runs in done:
                print(spread_row(name, summarise(runs)[1]))
        print()
        lines, ok = check_targets(results)
        print("\n".join(lines))
        for e in errors:
            print(f"error: {e}")
        print()
    else:
        _, ok = check_targets(results)
    for name, runs in done:
        med, spr = summarise(runs)
        line = {"variant": name, "seconds": seconds_of[name], "runs": len(runs), "rrd": args.rrd,
                "median": med}
        if len(runs) > 1:
            line["spread"] = spr
        line["per_run"] = runs
        print(json.dumps(_jsonable(line)))
    if errors and not done:
        return 2
    return 1 if (args.strict and not ok) else 0


if __name__ == "__main__":
    sys.exit(main())

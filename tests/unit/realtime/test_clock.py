"""DeadlineLoop on a SimClock (skip logic, no bursts, lateness), MonotonicClock bounds, and the RT report."""

from __future__ import annotations

import errno
import gc
import os
import subprocess
import sys
import time

import pytest

from hil.realtime import rt
from hil.realtime.clock import Clock, DeadlineLoop, MonotonicClock, SimClock, Tick

P = 1e-3


def test_clocks_satisfy_protocol() -> None:
    assert isinstance(SimClock(), Clock)
    assert isinstance(MonotonicClock(), Clock)


def test_simclock() -> None:
    c = SimClock(5.0)
    c.advance(0.5)
    assert c.now() == 5.5
    c.sleep_until(5.0)  # the past: no change
    assert c.now() == 5.5
    c.sleep_until(6.0)
    assert c.now() == 6.0
    c.oversleep(0.25)
    c.sleep_until(7.0)
    assert c.now() == 7.25
    c.sleep_until(8.0)  # the oversleep was one-shot
    assert c.now() == 8.0
    with pytest.raises(ValueError):
        c.advance(-1.0)
    with pytest.raises(ValueError):
        c.set(1.0)


def test_on_time_loop_hits_every_deadline() -> None:
    c = SimClock(100.0)
    loop = DeadlineLoop(P, c, start=100.0)
    ticks = []
    for _ in range(50):
        ticks.append(loop.wait())
        c.advance(0.3 * P)  # compute
        loop.mark_done()
    assert [t.k for t in ticks] == list(range(50))
    assert all(t.skipped == 0 and t.lateness_s == 0.0 for t in ticks)
    assert [t.deadline for t in ticks] == [100.0 + k * P for k in range(50)]
    assert loop.misses == 0 and loop.ticks == 50
    assert loop.compute.count == 50
    assert loop.compute.max == pytest.approx(300.0)  # µs
    assert loop.lateness.max == 0.0


def test_default_start_is_first_wait() -> None:
    c = SimClock(3.0)
    loop = DeadlineLoop(P, c)
    c.advance(0.5)  # set-up time between construction and the first wait is not a miss
    t0 = loop.wait()
    assert (t0.k, t0.deadline, t0.skipped) == (0, 3.5, 0)
    assert loop.wait().deadline == pytest.approx(3.5 + P)
    assert loop.misses == 0


def test_stall_skips_missed_slots_without_burst() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(P, c, start=0.0)
    for _ in range(3):
        loop.wait()
    c.advance(5.5 * P)  # a 5.5 ms stall while computing slot 2
    t = loop.wait()
    # now = 7.5 ms: slots 3..7 have passed; resume at slot 8, at its deadline, not at once.
    assert t.k == 8 and t.skipped == 5
    assert t.deadline == pytest.approx(8 * P) and c.now() == pytest.approx(8 * P)
    assert t.lateness_s == 0.0
    assert loop.misses == 5
    # and afterwards one tick per period again: no burst of the skipped slots
    wakes = []
    for _ in range(5):
        wakes.append(loop.wait())
    assert [w.k for w in wakes] == [9, 10, 11, 12, 13]
    assert all(w.skipped == 0 for w in wakes)
    assert [round(w.woke / P) for w in wakes] == [9, 10, 11, 12, 13]
    assert loop.misses == 5


def test_small_overrun_skips_exactly_one_slot() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(P, c, start=0.0)
    loop.wait()
    c.advance(1.0001 * P)  # compute ran just past the next deadline
    t = loop.wait()
    assert (t.k, t.skipped) == (2, 1)
    assert loop.misses == 1


def test_entry_exactly_at_deadline_is_not_a_miss() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(0.5, c, start=0.0)  # exact binary floats
    loop.wait()
    c.advance(0.5)
    t = loop.wait()
    assert (t.k, t.skipped, t.lateness_s) == (1, 0, 0.0)


def test_late_wake_is_lateness_then_skip() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(P, c, start=0.0)
    loop.wait()
    c.oversleep(0.4 * P)
    t1 = loop.wait()
    assert t1.k == 1 and t1.lateness_s == pytest.approx(0.4 * P) and t1.skipped == 0
    assert loop.lateness.max == pytest.approx(400.0)
    # a wake 2.5 periods late: reported as lateness; the next wait skips the slots that passed meanwhile
    c.oversleep(2.5 * P)
    t2 = loop.wait()
    assert t2.k == 2 and t2.lateness_s == pytest.approx(2.5 * P)
    t3 = loop.wait()
    assert t3.k == 5 and t3.skipped == 2 and t3.lateness_s == 0.0
    assert loop.misses == 2
    assert loop.lateness.count == 4


def test_deadlines_are_absolute_no_drift() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(P, c, start=0.0)
    for _ in range(10_000):
        t = loop.wait()
        c.advance(1e-7)
    assert t.k == 9_999
    assert t.deadline == 9_999 * P  # computed as t0 + k * P, not accumulated


def test_tick_and_summary() -> None:
    c = SimClock(0.0)
    loop = DeadlineLoop(P, c, start=1.0)
    t = loop.wait()
    assert t == Tick(0, 1.0, 1.0, 0.0, 0)
    with pytest.raises(RuntimeError):
        DeadlineLoop(P, c).mark_done()
    s = loop.summary()
    assert s["ticks"] == 1 and s["misses"] == 0
    assert set(s["lateness_us"]) == {"p50", "p99", "p99_9", "max", "n"}  # type: ignore[arg-type]


def test_loop_refuses_bad_period_and_margin() -> None:
    with pytest.raises(ValueError):
        DeadlineLoop(0.0, SimClock())
    with pytest.raises(ValueError):
        DeadlineLoop(1e-4, MonotonicClock(spin_margin_s=200e-6))  # 10 kHz with a 200 µs spin: throttled
    with pytest.raises(ValueError):
        MonotonicClock(spin_margin_s=-1.0)
    DeadlineLoop(1e-3, MonotonicClock(spin_margin_s=200e-6))


def test_monotonic_clock_never_returns_early_and_spin_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    # No wall-clock luck: a fake time source that only moves when slept on or read.
    state = {"t": 0.0, "reads": 0}
    sleeps: list[float] = []

    def mono() -> float:
        state["reads"] += 1
        state["t"] += 1e-6  # every read costs 1 µs
        return state["t"]

    def sleep(dt: float) -> None:
        sleeps.append(dt)
        state["t"] += dt

    monkeypatch.setattr(time, "monotonic", mono)
    monkeypatch.setattr(time, "sleep", sleep)
    clk = MonotonicClock(spin_margin_s=200e-6)
    clk.sleep_until(0.010)
    assert state["t"] >= 0.010
    assert len(sleeps) == 1 and sleeps[0] == pytest.approx(0.010 - 200e-6 - 1e-6)
    assert state["reads"] <= 2 + 200  # spin reads bounded by the margin (1 µs per read)
    state["reads"] = 0
    clk.sleep_until(0.0)  # the past: no sleep, no spin
    assert state["reads"] <= 2 and len(sleeps) == 1


# ---- rt: refused steps are reported, never raised ----


@pytest.fixture
def no_side_effects(monkeypatch: pytest.MonkeyPatch) -> list[tuple[object, ...]]:
    """Record instead of changing this test process's scheduling, affinity, memory locks and slack."""
    calls: list[tuple[object, ...]] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: calls.append(("affinity", pid, set(cpus))))
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, pol, p: calls.append(("sched", pid, pol)))
    monkeypatch.setattr(rt, "_libc_call", lambda name, *a: calls.append((name, *a)))
    return calls


def _eperm(*_a: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_apply_rt_all_granted(no_side_effects: list[tuple[object, ...]]) -> None:
    opts = rt.RtOptions(keep_awake="none", gc_mode="default")
    with rt.apply_rt(opts) as rep:
        assert rep.summary() == (
            "rt: SCHED_FIFO 50 ok, cpu1 ok, mlockall ok, slack 1ns ok, dma_latency off, gc default, "
            "keep-awake none"
        )
        assert rep.item("sched").got and rep.refused == ()
    assert ("affinity", 0, {1}) in no_side_effects
    assert ("sched", 0, os.SCHED_FIFO) in no_side_effects
    assert ("mlockall", rt.MCL_CURRENT | rt.MCL_FUTURE | rt.MCL_ONFAULT) in no_side_effects
    assert ("prctl", rt.PR_SET_TIMERSLACK, 1, 0, 0, 0) in no_side_effects
    assert [c[0] for c in no_side_effects][:2] == ["affinity", "sched"]  # pinned before going FIFO


def test_apply_rt_refused_steps_are_reported(
    monkeypatch: pytest.MonkeyPatch, no_side_effects: list[tuple[object, ...]]
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _eperm)
    monkeypatch.setattr(os, "sched_setaffinity", lambda *a: (_ for _ in ()).throw(OSError(errno.EINVAL, "x")))
    monkeypatch.setattr(rt, "_libc_call", _eperm)
    monkeypatch.setattr(rt, "DMA_LATENCY_PATH", "/nonexistent/cpu_dma_latency")
    rep = rt.apply_rt(rt.RtOptions(dma_latency=True, keep_awake="none", gc_mode="default"))
    assert rep.summary() == (
        "rt: SCHED_FIFO 50 refused (EPERM), cpu1 refused (EINVAL), mlockall refused (EPERM), "
        "slack 1ns refused (EPERM), dma_latency refused (ENOENT), gc default, keep-awake none"
    )
    assert {it.name for it in rep.refused} == {"sched", "cpu", "mlock", "timer_slack", "dma_latency"}
    assert rep.dma_fd is None
    rep.release()
    rep.release()  # idempotent


def test_apply_rt_nothing_asked(no_side_effects: list[tuple[object, ...]]) -> None:
    opts = rt.RtOptions(
        fifo_priority=None, cpu=None, mlock=False, gc_mode="default", keep_awake="none", timer_slack_ns=None
    )
    rep = rt.apply_rt(opts)
    assert no_side_effects == []
    assert all(it.status == "off" for it in rep.items)
    assert rep.summary().startswith("rt: sched default, cpu unpinned, mlockall off")


def test_apply_rt_gc_modes_are_undone(no_side_effects: list[tuple[object, ...]]) -> None:
    assert gc.isenabled()
    with rt.apply_rt(rt.RtOptions(gc_mode="disable", keep_awake="none")) as rep:
        assert not gc.isenabled() and rep.item("gc").text == "gc disabled"
    assert gc.isenabled()
    before = gc.get_freeze_count()
    with rt.apply_rt(rt.RtOptions(gc_mode="freeze", keep_awake="none")):
        assert gc.get_freeze_count() > before
    assert gc.get_freeze_count() == 0


def test_default_keep_awake_is_idle_spinner() -> None:
    assert rt.RtOptions().keep_awake == "idle-spinner"


_CHILD = """
import sys, time
from hil.realtime import rt
rep = rt.apply_rt(rt.RtOptions(fifo_priority=None, cpu=None, mlock=False, gc_mode="default",
                               timer_slack_ns=None, keep_awake="idle-spinner"))
print(rep.spinner_pid, flush=True)
time.sleep(30)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.timeout(20)
def test_spinner_is_idle_and_dies_with_its_parent() -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", _CHILD],
        stdout=subprocess.PIPE,
        text=True,
        cwd=os.path.dirname(os.path.dirname(rt.__file__)),
    )
    try:
        assert parent.stdout is not None
        spinner = int(parent.stdout.readline())
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and os.sched_getscheduler(spinner) != os.SCHED_IDLE:
            time.sleep(0.01)
        assert os.sched_getscheduler(spinner) == os.SCHED_IDLE
    finally:
        parent.kill()
        parent.wait(5)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and _alive(spinner):
        time.sleep(0.01)
    assert not _alive(spinner)


@pytest.mark.timeout(20)
def test_release_stops_the_spinner(no_side_effects: list[tuple[object, ...]]) -> None:
    with rt.apply_rt(rt.RtOptions(cpu=None, gc_mode="default")) as rep:
        pid = rep.spinner_pid
        assert pid is not None
        assert rep.item("keep_awake").text == f"keep-awake idle-spinner pid {pid} (unpinned)"
    assert not _alive(pid)


def test_mlockall_falls_back_without_onfault(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []

    def libc(name: str, *args: int) -> None:
        calls.append(args[0])
        if args[0] & rt.MCL_ONFAULT:
            raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(rt, "_libc_call", libc)
    rt._mlockall()
    assert calls == [rt.MCL_CURRENT | rt.MCL_FUTURE | rt.MCL_ONFAULT, rt.MCL_CURRENT | rt.MCL_FUTURE]


def test_monotonic_clock_spin_yield(monkeypatch: pytest.MonkeyPatch) -> None:
    state = {"t": 0.0}
    yields: list[int] = []

    def mono() -> float:
        state["t"] += 1e-6
        return state["t"]

    monkeypatch.setattr(time, "monotonic", mono)
    monkeypatch.setattr(time, "sleep", lambda dt: state.__setitem__("t", state["t"] + dt))
    monkeypatch.setattr(os, "sched_yield", lambda: yields.append(1))
    MonotonicClock(spin_margin_s=50e-6, spin_yield=True).sleep_until(0.001)
    assert state["t"] >= 0.001 and 0 < len(yields) <= 50
    yields.clear()
    MonotonicClock(spin_margin_s=50e-6).sleep_until(0.002)
    assert yields == []  # off by default


def test_catch_up_moves_a_late_wake_to_the_clock_slot_and_counts_the_misses() -> None:
    from hil.realtime.clock import DeadlineLoop, SimClock

    clock = SimClock()
    loop = DeadlineLoop(0.001, clock, start=0.0)
    t0 = loop.wait()
    assert loop.catch_up(t0).k == 0
    clock.oversleep(0.0055)  # the sleep for slot 1 returns 5.5 ms late: the clock is in slot 6
    late = loop.catch_up(loop.wait())
    assert late.k == 6 and loop.misses == 5
    nxt = loop.wait()
    assert nxt.k == 7 and nxt.skipped == 0


def test_compute_cpu_counts_the_threads_own_cpu_not_time_it_waited() -> None:
    loop = DeadlineLoop(0.001, SimClock())
    loop.wait()
    t0 = time.thread_time()
    while time.thread_time() - t0 < 0.002:  # 2 ms of this thread's CPU
        pass
    loop.mark_done()
    loop.wait()
    time.sleep(0.005)  # 5 ms off the CPU: wall time, no CPU time
    loop.mark_done()
    burned, slept = loop.compute_cpu.samples()
    assert 1900.0 <= burned < 50_000.0
    assert slept < 1000.0
    assert "compute_cpu_us" in loop.summary()

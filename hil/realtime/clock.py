"""Time for the daemons, injected: a wall clock, a simulated clock, and the absolute-deadline loop.

One clock everywhere: :func:`time.monotonic` (``CLOCK_MONOTONIC`` on Linux, 1 ns resolution). It is the clock
``time.sleep`` itself waits on, it never jumps, and it is system-wide, so send times carried in frames can be
compared between the two daemons on one host. (On Linux ``time.perf_counter`` reads the same clock.)

:class:`MonotonicClock` sleeps to the deadline minus ``spin_margin_s`` and spins the rest. The spin per call
is bounded by the margin, so a 1 kHz SCHED_FIFO loop with the default 200 µs margin spins at most 20 % of a
core, well under the kernel's RT throttling limit (a FIFO task using more than 95 % of a core is paused
~50 ms/s).
Keep the margin well below the period: :class:`DeadlineLoop` refuses a margin of half a period or more.

:class:`DeadlineLoop` keeps absolute deadlines ``t0 + k * period``. When :meth:`DeadlineLoop.wait` is called
after one or more deadlines have already passed, those slots are skipped, counted in ``misses``, and the loop
resumes at the next future slot: missed cycles are never run in a burst, and a tick never starts before its
deadline.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from hil.realtime.stats import LatencyStats


@runtime_checkable
class Clock(Protocol):
    """Where the loops get their time from."""

    def now(self) -> float:
        """Seconds on a monotonic clock."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return at ``now() >= t`` (at once if ``t`` has passed)."""
        ...


class MonotonicClock:
    """The wall clock: ``time.monotonic``, sleep to ``t - spin_margin_s`` then spin to ``t``.

    ``spin_margin_s = 0`` gives a plain ``time.sleep``. The spin is bounded by the margin on every call. With
    ``spin_yield`` the spin calls ``os.sched_yield()`` each turn, so another SCHED_FIFO task of the same
    priority on the core (they never preempt each other) can run meanwhile, e.g. to take a frame off the bus.
    Off by default: it does not help either loop meet its own deadline.
    """

    def __init__(self, spin_margin_s: float = 200e-6, spin_yield: bool = False) -> None:
        if not spin_margin_s >= 0.0:
            raise ValueError(f"spin_margin_s must be >= 0, got {spin_margin_s}")
        self.spin_margin_s = spin_margin_s
        self.spin_yield = spin_yield

    def now(self) -> float:
        """``time.monotonic()``."""
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        """Sleep until ``t - spin_margin_s`` (re-sleeping if woken early), then spin until ``t``."""
        margin = self.spin_margin_s
        mono = time.monotonic
        sleep = time.sleep
        while True:
            rest = t - mono()
            if rest <= margin:
                break
            sleep(rest - margin)
        if self.spin_yield:
            yield_ = os.sched_yield
            while mono() < t:
                yield_()
        else:
            while mono() < t:
                pass


class SimClock:
    """A manual clock for tests and lock-step runs: time moves only by advance, set or sleeping.

    :meth:`sleep_until` jumps straight to the deadline (never backwards), plus a one-shot delay queued with
    :meth:`oversleep` to model a late wake-up.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._oversleep = 0.0

    def now(self) -> float:
        """The current simulated time."""
        return self._t

    def sleep_until(self, t: float) -> None:
        """Set the time to ``max(now, t)`` plus any queued oversleep."""
        self._t = max(self._t, t) + self._oversleep
        self._oversleep = 0.0

    def advance(self, dt: float) -> None:
        """Move time forward by ``dt`` seconds (models compute time or a stall)."""
        if dt < 0:
            raise ValueError(f"SimClock cannot go backwards (dt={dt})")
        self._t += dt

    def set(self, t: float) -> None:
        """Move time forward to ``t``."""
        if t < self._t:
            raise ValueError(f"SimClock cannot go backwards ({t} < {self._t})")
        self._t = float(t)

    def oversleep(self, dt: float) -> None:
        """Make the next :meth:`sleep_until` return ``dt`` seconds after its deadline."""
        if dt < 0:
            raise ValueError(f"oversleep must be >= 0, got {dt}")
        self._oversleep = dt


@dataclass(frozen=True, slots=True)
class Tick:
    """One cycle of a :class:`DeadlineLoop`.

    ``k``: slot index (deadline ``t0 + k * period``); ``woke``: clock time on return from the sleep;
    ``lateness_s = woke - deadline`` (>= 0); ``skipped``: slots passed over just before this one.
    """

    k: int
    deadline: float
    woke: float
    lateness_s: float
    skipped: int


class DeadlineLoop:
    """A periodic loop on absolute deadlines ``t0 + k * period_s``; skips missed slots, measures itself.

    ``start`` is ``t0``; by default it is ``clock.now()`` at the first :meth:`wait`, which then returns at
    once with ``k = 0``. Statistics, in µs: ``lateness`` (wake lateness of every tick), ``compute`` (time
    from wake to :meth:`mark_done` on the loop's clock) and ``compute_cpu`` (the calling thread's CPU time
    in the same window, :func:`time.thread_time`: what the loop itself used, without the time other
    threads or processes ran on its CPU meanwhile); ``misses`` counts skipped slots, ``ticks`` the ticks
    returned.
    ``stats_capacity`` is the number of samples each :class:`~hil.realtime.stats.LatencyStats` keeps exactly.
    """

    def __init__(
        self,
        period_s: float,
        clock: Clock,
        start: float | None = None,
        *,
        stats_capacity: int = 1 << 20,
    ) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        margin = getattr(clock, "spin_margin_s", 0.0)
        if margin >= period_s / 2:
            raise ValueError(
                f"spin margin {margin * 1e6:.0f} us is not below half the period ({period_s * 1e6:.0f} us): "
                "the loop would spin most of a core and be RT-throttled"
            )
        self.period_s = period_s
        self.clock = clock
        self.t0: float | None = None if start is None else float(start)
        self.misses = 0
        self.ticks = 0
        self.lateness = LatencyStats(stats_capacity)
        self.compute = LatencyStats(stats_capacity)
        self.compute_cpu = LatencyStats(stats_capacity)
        self._next_k = 0
        self._woke = math.nan
        self._woke_cpu = 0.0

    def deadline(self, k: int) -> float:
        """Deadline of slot ``k``: ``t0 + k * period_s`` (by default ``t0`` is set by the first wait)."""
        if self.t0 is None:
            raise RuntimeError("deadline() before the first wait() of a loop without a start time")
        return self.t0 + k * self.period_s

    def wait(self) -> Tick:
        """Sleep until the next slot's deadline and return its :class:`Tick`.

        If the next slot's deadline has already passed on entry, every passed slot is skipped (counted in
        ``misses`` and ``Tick.skipped``) and the loop sleeps to the first deadline still in the future.
        """
        clock = self.clock
        k = self._next_k
        now = clock.now()
        if self.t0 is None:
            self.t0 = now
        skipped = 0
        if now > self.deadline(k):
            k2 = max(k + 1, int((now - self.t0) // self.period_s) + 1)
            while self.deadline(k2) <= now:  # guard the float division at slot edges
                k2 += 1
            while k2 - 1 > k and self.deadline(k2 - 1) > now:
                k2 -= 1
            skipped = k2 - k
            k = k2
            self.misses += skipped
        deadline = self.deadline(k)
        clock.sleep_until(deadline)
        woke = clock.now()
        self._woke = woke
        self._woke_cpu = time.thread_time()
        self._next_k = k + 1
        self.ticks += 1
        lateness = woke - deadline
        self.lateness.add(lateness * 1e6)
        return Tick(k, deadline, woke, lateness, skipped)

    def catch_up(self, tick: Tick) -> Tick:
        """``tick``, or — if the clock already stands in a later slot (a pause during the sleep itself) — a
        tick for the slot the clock is in; the slots passed over are counted in ``misses``."""
        if self.t0 is None:
            return tick
        k_clock = int((self.clock.now() - self.t0) // self.period_s)
        if k_clock <= tick.k:
            return tick
        skipped = k_clock - tick.k
        self.misses += skipped
        self._next_k = k_clock + 1
        return Tick(k_clock, self.deadline(k_clock), tick.woke, tick.lateness_s, tick.skipped + skipped)

    def mark_done(self) -> float:
        """Record the compute time since the last wake (µs, into ``compute``) and return it in seconds."""
        dt = self.clock.now() - self._woke
        if math.isnan(dt):
            raise RuntimeError("mark_done() before the first wait()")
        self.compute.add(dt * 1e6)
        self.compute_cpu.add((time.thread_time() - self._woke_cpu) * 1e6)
        return dt

    def summary(self) -> dict[str, object]:
        """``{"ticks", "misses", "lateness_us": {...}, "compute_us": {...}}`` for reports and logs."""
        return {
            "ticks": self.ticks,
            "misses": self.misses,
            "lateness_us": self.lateness.to_dict(),
            "compute_us": self.compute.to_dict(),
            "compute_cpu_us": self.compute_cpu.to_dict(),
        }

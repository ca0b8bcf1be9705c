"""Latency measurement for the hot loops: constant-time ``add``, no growing containers.

:class:`LatencyStats` takes values in microseconds (wake lateness, compute time, frame age). It keeps

- the first ``capacity`` samples exactly, in a float64 array allocated once (default 2**20: 17 min at 1 kHz),
  so percentiles are exact (``numpy.percentile``, linear interpolation) while ``count <= capacity``;
- every sample in a fixed log-bucket histogram (16 buckets per octave, from 2**-10 µs to 2**40 µs), which
  answers percentiles once the exact buffer is full, to within one bucket (about 4.4 % relative);
- exact ``count``, ``max``, ``min`` and ``mean`` over all samples, and a window maximum that
  :meth:`LatencyStats.window_max_and_reset` hands to a 10 ms status frame.

Values below 2**-10 µs (including zero and negatives) fall into the histogram's lowest bucket; the exact
buffer, ``min`` and ``max`` keep them as they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import frexp

import numpy as np

_SUB = 16  # histogram buckets per octave
_LOW_EXP = -10  # lowest octave: [2**-10, 2**-9) µs
_HIGH_EXP = 40  # values >= 2**40 µs (12 days) land in the last bucket
_NBUCKETS = (_HIGH_EXP - _LOW_EXP) * _SUB + 1  # + bucket 0 for everything below 2**-10
_LOWEST = 2.0**_LOW_EXP
_OFFSET = 1 - (1 + _LOW_EXP) * _SUB  # bucket = e * _SUB + int((m - 0.5) * 2 * _SUB) + _OFFSET


def _bucket(x: float) -> int:
    """Histogram bucket of ``x`` (µs): 0 below 2**-10, then ``_SUB`` per octave, clamped at the top."""
    if not x >= _LOWEST:  # also catches NaN
        return 0
    m, e = frexp(x)  # x = m * 2**e, 0.5 <= m < 1, so x is in octave [2**(e-1), 2**e)
    i = e * _SUB + int((m - 0.5) * (2 * _SUB)) + _OFFSET
    return i if i < _NBUCKETS else _NBUCKETS - 1


def _bucket_value(i: int) -> float:
    """Geometric middle of bucket ``i`` (its representative value)."""
    if i == 0:
        return 0.0
    j = i - 1
    lo = 2.0 ** (_LOW_EXP + j // _SUB) * (1.0 + (j % _SUB) / _SUB)
    hi = 2.0 ** (_LOW_EXP + j // _SUB) * (1.0 + (j % _SUB + 1) / _SUB)
    return math.sqrt(lo * hi)


class LatencyStats:
    """Running statistics of microsecond values: O(1) :meth:`add`, exact percentiles up to ``capacity``."""

    __slots__ = ("_buf", "_hist", "_n", "_max", "_min", "_sum", "_wmax", "_wn", "capacity")

    def __init__(self, capacity: int = 1 << 20) -> None:
        if capacity < 0:
            raise ValueError(f"capacity must be >= 0, got {capacity}")
        self.capacity = capacity
        # touched now (numpy maps pages lazily): memory is spent at start-up, not growing during a run
        self._buf = np.empty(capacity, dtype=np.float64)
        self._buf.fill(0.0)
        self._hist = [0] * _NBUCKETS  # a list: an item increment costs ~30 ns, a numpy one ~200 ns
        self.reset()

    def reset(self) -> None:
        """Forget every sample (the buffers stay allocated)."""
        self._hist[:] = [0] * _NBUCKETS
        self._n = 0
        self._max = -math.inf
        self._min = math.inf
        self._sum = 0.0
        self._wmax = -math.inf
        self._wn = 0

    def add(self, x: float) -> None:
        """Record one value in µs. Constant time; allocates no container."""
        n = self._n
        if n < self.capacity:
            self._buf[n] = x
        self._hist[_bucket(x)] += 1
        self._n = n + 1
        self._sum += x
        if x > self._max:
            self._max = x
        if x < self._min:
            self._min = x
        if x > self._wmax:
            self._wmax = x
        self._wn += 1

    @property
    def count(self) -> int:
        """Number of values added since the last :meth:`reset`."""
        return self._n

    @property
    def max(self) -> float:
        """Largest value, NaN when empty."""
        return self._max if self._n else math.nan

    @property
    def min(self) -> float:
        """Smallest value, NaN when empty."""
        return self._min if self._n else math.nan

    @property
    def mean(self) -> float:
        """Mean value, NaN when empty."""
        return self._sum / self._n if self._n else math.nan

    @property
    def exact(self) -> bool:
        """True while every sample is in the exact buffer (percentiles are then exact)."""
        return self._n <= self.capacity

    def samples(self) -> np.ndarray:
        """A read-only view of the exactly kept samples (the first ``capacity``), in arrival order."""
        view = self._buf[: min(self._n, self.capacity)]
        view.flags.writeable = False
        return view

    def percentiles(self, qs: Sequence[float] = (50.0, 99.0, 99.9)) -> tuple[float, ...]:
        """Percentiles ``qs`` (0–100) of all values; NaN each when empty.

        Exact (``numpy.percentile``, linear) while :attr:`exact`; afterwards from the histogram, to within one
        bucket, clamped to [min, max].
        """
        if self._n == 0:
            return tuple(math.nan for _ in qs)
        if self.exact:
            return tuple(float(v) for v in np.percentile(self._buf[: self._n], list(qs)))
        cum = np.cumsum(np.asarray(self._hist, dtype=np.int64))
        out = []
        for q in qs:
            rank = min(self._n - 1, max(0, math.ceil(q / 100.0 * self._n) - 1))
            i = int(np.searchsorted(cum, rank + 1))
            out.append(min(self._max, max(self._min, _bucket_value(i))))
        return tuple(out)

    def window_max_and_reset(self) -> float:
        """Largest value since the previous call (0.0 if none came), and start a new window."""
        w = self._wmax if self._wn else 0.0
        self._wmax = -math.inf
        self._wn = 0
        return w

    def to_dict(self) -> dict[str, float | int]:
        """``{"p50", "p99", "p99_9", "max", "n"}``: the summary a report or a log line needs."""
        p50, p99, p999 = self.percentiles((50.0, 99.0, 99.9))
        return {"p50": p50, "p99": p99, "p99_9": p999, "max": self.max, "n": self._n}

    def __repr__(self) -> str:
        d = self.to_dict()
        return (
            f"LatencyStats(n={d['n']}, p50={d['p50']:.1f}, p99={d['p99']:.1f}, "
            f"p99.9={d['p99_9']:.1f}, max={d['max']:.1f} µs)"
        )

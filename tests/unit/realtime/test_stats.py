"""LatencyStats against numpy: exact percentiles, histogram fallback, window maximum."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.realtime.stats import LatencyStats, _bucket, _bucket_value

QS = (50.0, 99.0, 99.9)


def _filled(values: np.ndarray, capacity: int = 1 << 20) -> LatencyStats:
    s = LatencyStats(capacity)
    for v in values:
        s.add(float(v))
    return s


def test_empty() -> None:
    s = LatencyStats(16)
    assert s.count == 0
    assert all(math.isnan(p) for p in s.percentiles(QS))
    assert math.isnan(s.max)
    assert s.window_max_and_reset() == 0.0
    d = s.to_dict()
    assert d["n"] == 0 and math.isnan(d["p50"])


@pytest.mark.parametrize("dist", ["lognormal", "uniform", "with_outliers"])
def test_percentiles_match_numpy(dist: str) -> None:
    rng = np.random.default_rng(7)
    if dist == "lognormal":
        x = rng.lognormal(3.0, 1.0, 60_000)
    elif dist == "uniform":
        x = rng.uniform(0.0, 1000.0, 5_001)
    else:
        x = np.concatenate([rng.normal(25.0, 3.0, 30_000), [5_000.0, 10_155.0, 660.0]])
    s = _filled(x)
    assert s.count == len(x)
    assert s.exact
    np.testing.assert_allclose(s.percentiles(QS), np.percentile(x, QS), rtol=0, atol=0)
    assert s.max == x.max()
    assert s.min == x.min()
    assert s.mean == pytest.approx(x.mean())
    d = s.to_dict()
    assert set(d) == {"p50", "p99", "p99_9", "max", "n"}
    assert d["p99_9"] == pytest.approx(np.percentile(x, 99.9))
    assert d["n"] == len(x)


def test_histogram_fallback_beyond_capacity() -> None:
    rng = np.random.default_rng(1)
    x = rng.lognormal(2.0, 1.5, 20_000)
    s = _filled(x, capacity=1_000)
    assert not s.exact
    assert s.count == len(x)
    assert len(s.samples()) == 1_000
    np.testing.assert_array_equal(s.samples(), x[:1_000])
    assert s.max == x.max()  # max stays exact
    got = np.array(s.percentiles(QS))
    want = np.percentile(x, QS)
    np.testing.assert_allclose(got, want, rtol=0.05)  # one bucket is ~4.4 %


def test_buckets_are_monotonic_and_cover_their_values() -> None:
    xs = np.geomspace(2.0**-10, 2.0**39, 5_000)
    idx = [_bucket(float(v)) for v in xs]
    assert idx == sorted(idx)
    for v, i in zip(xs, idx):
        assert _bucket_value(i) == pytest.approx(v, rel=0.07)
    assert _bucket(0.0) == 0 and _bucket(-3.0) == 0 and _bucket(math.nan) == 0
    assert _bucket(1e300) == _bucket(2.0**41)


def test_window_max_and_reset() -> None:
    s = LatencyStats(100)
    for v in (3.0, 9.0, 1.0):
        s.add(v)
    assert s.window_max_and_reset() == 9.0
    assert s.window_max_and_reset() == 0.0
    s.add(-2.0)
    s.add(-1.0)
    assert s.window_max_and_reset() == -1.0
    assert s.max == 9.0 and s.count == 5  # the window does not touch the totals


def test_reset_and_samples_are_read_only() -> None:
    s = _filled(np.arange(10.0), capacity=4)
    view = s.samples()
    with pytest.raises(ValueError):
        view[0] = 1.0
    s.reset()
    assert s.count == 0 and len(s.samples()) == 0
    s.add(5.0)
    assert s.percentiles((50.0,)) == (5.0,)


def test_zero_capacity_uses_histogram_only() -> None:
    s = _filled(np.full(100, 10.0), capacity=0)
    assert s.percentiles((50.0,))[0] == pytest.approx(10.0)  # clamped to [min, max]
    with pytest.raises(ValueError):
        LatencyStats(-1)

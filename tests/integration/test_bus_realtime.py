"""The real-time closed loop over the bus (`hil run`, rt set-up on) performs like `hil sim`.

In real time each daemon runs on its own wall clock, so wake-up jitter moves some commands by a cycle and
the metrics differ slightly from the lock-step simulation; the tolerances below bound that difference
(figures behind them in ``TOLERANCES``).

The comparison uses a run that held real time (``held_realtime_run``: up to four runs, the first without a
tripped supervisor or many skipped slots; see ``realtime_trouble`` in conftest.py) -- a run during which the
VM was paused or the CPU was shared with other real-time work is not the closed loop these metrics
describe. The timing figures themselves are not judged here (they belong to benchmarks); only the shape of
the ``timing`` report is.
"""

from __future__ import annotations

import json
import math

import pytest

from tests.integration.conftest import run_summary

pytestmark = [pytest.mark.bus, pytest.mark.timeout(110)]

# metric: allowed |real time - sim| as (absolute, relative to the sim value); the larger of the two applies.
# Measured (smc-smdo, paper-load-step, 2 vCPU VM shared with other jobs, 13 runs that held real time):
# |speed drop - sim| <= 0.045 rpm, rise time and estimation delay identical, recovery within 1 ms,
# overshoot within 0.04 %, steady-state error within 0.06 rpm, estimation error within 0.016 N*m.
# The tolerances leave room for a few more skipped slots near the load step than seen in those runs.
TOLERANCES: dict[str, tuple[float, float]] = {
    "speed_drop_rpm": (3.0, 0.15),
    "rise_time_s": (0.005, 0.0),
    "recovery_time_s": (0.020, 0.0),
    "overshoot_pct": (0.5, 0.0),
    "steady_state_error_rpm": (0.5, 0.0),
    "estimation_delay_s": (0.005, 0.0),
    "estimation_error_nm": (0.2, 0.0),
}


def test_realtime_metrics_match_sim(held_realtime_run, sim_reference):
    _, sim = sim_reference("smc-smdo")
    run = held_realtime_run()
    assert run.result["mode"] == "realtime"
    got = run.result["metrics"]
    report, off = [], []
    for key, (abs_tol, rel_tol) in TOLERANCES.items():
        ref, val = sim[key], got[key]
        assert ref is not None, f"hil sim did not produce {key}"
        if val is None:
            off.append(f"{key}: None in real time, {ref} in hil sim")
            continue
        tol = max(abs_tol, rel_tol * abs(ref))
        report.append(f"{key} {val} vs {ref}")
        if not abs(val - ref) <= tol:
            off.append(f"{key}: {val} in real time, {ref} in hil sim (allowed +-{tol:g})")
    print("; ".join(report))
    assert not off, "real-time metrics off hil sim:\n" + "\n".join(off) + "\n" + run_summary(run)


def _check_stat(d, name: str) -> None:
    assert isinstance(d, dict), f"{name}: {d!r} is not an object"
    for q in ("p50", "p99", "max"):
        v = d.get(q)
        assert isinstance(v, (int, float)) and not isinstance(v, bool), f"{name}.{q} = {v!r}"
        assert math.isfinite(v) and v >= 0, f"{name}.{q} = {v!r}"
    assert d["p50"] <= d["p99"] <= d["max"], f"{name}: percentiles out of order {d}"


def test_realtime_timing_report_shape(realtime_run):
    """``timing`` has the documented keys and types (values are measured by benchmarks, not judged here)."""
    run = realtime_run(0)
    result = run.result
    assert json.loads(json.dumps(result)) == result, "the result is not plain JSON"
    assert json.loads((run.out / "result.json").read_text()) == result
    timing = result["timing"]
    for key in ("loop_lateness_us", "round_trip_us", "deadline_misses", "frames_lost", "bus_load_pct"):
        assert key in timing, f"timing lacks {key}: {sorted(timing)}"
    _check_stat(timing["loop_lateness_us"], "loop_lateness_us")
    _check_stat(timing["round_trip_us"], "round_trip_us")
    for key in ("deadline_misses", "frames_lost"):
        v = timing[key]
        assert isinstance(v, int) and not isinstance(v, bool) and v >= 0, f"{key} = {v!r}"
    load = timing["bus_load_pct"]
    assert isinstance(load, float) and 0 < load < 100, f"bus_load_pct = {load!r}"
    assert result["mode"] == "realtime" and set(result["rt"]) == {"plant", "ctrl"}
    assert all(isinstance(v, str) and v.startswith("rt:") for v in result["rt"].values()), result["rt"]

"""The real-time closed loop over the bus (`hil run`, rt set-up on) performs like `hil sim`.

In real time each daemon runs on its own wall clock, so wake-up jitter moves some commands by a cycle and
the metrics differ slightly from the lock-step simulation; the tolerances below bound that difference
(figures behind them in ``TOLERANCES``).

A run in which the machine did not hold real time at all -- a supervisor tripped: the plant went SAFE (no
command for 5 ms) or the controller went through FAULT and back (no feedback for 5 ms), which happens when
the VM is paused or the CPU is shared with other real-time work -- is not a closed-loop run any more; its
metrics say nothing about the control code. Such a run is repeated, up to ``MAX_ATTEMPTS`` runs in all;
the test fails if none held real time, and says why. The timing figures themselves are not judged here
(they belong to benchmarks); only the shape of the ``timing`` report is.
"""

from __future__ import annotations

import json
import math

import pytest

pytestmark = [pytest.mark.bus, pytest.mark.timeout(110)]

MAX_ATTEMPTS = 3

# metric: allowed |real time - sim| as (absolute, relative to the sim value); the larger of the two applies.
# The observer metrics (estimation_delay_s, estimation_error_nm) are left out: the controller's record drifts
# off the plant's cycle grid by one cycle per skipped plant slot (see test_bus_silence.py,
# test_controller_record_stays_on_the_plant_cycle_grid), which moves d_hat in time in the merged signals.
TOLERANCES: dict[str, tuple[float, float]] = {
    "speed_drop_rpm": (3.0, 0.15),
    "rise_time_s": (0.005, 0.0),
    "recovery_time_s": (0.020, 0.0),
    "overshoot_pct": (0.5, 0.0),
    "steady_state_error_rpm": (0.5, 0.0),
}


def supervision_trips(run) -> list[str]:
    """Why this run did not hold real time (empty: it did)."""
    plant, ctrl = run.stats("plant"), run.stats("ctrl")
    why = []
    if plant["safe_state_entries_s"]:
        why.append(f"plant SAFE at t = {plant['safe_state_entries_s']} s")
    # the controller always faults once at the very end, when the plant stops; a recovery means mid-run
    if ctrl["recoveries_s"]:
        why.append(f"controller FAULT and back {len(ctrl['recoveries_s'])} time(s)")
    return why


def _summary(run) -> str:
    t = run.result["timing"]
    return (f"{run.out.name}: {'; '.join(supervision_trips(run)) or 'held real time'} "
            f"(deadline misses {t['deadline_misses']}, frames lost {t['frames_lost']}, "
            f"round trip max {t['round_trip_us']['max']} us)")


def test_realtime_metrics_match_sim(realtime_run, sim_reference):
    _, sim = sim_reference("smc-smdo")
    attempts = []
    for i in range(MAX_ATTEMPTS):
        run = realtime_run(i)
        attempts.append(run)
        assert run.result["mode"] == "realtime"
        if not supervision_trips(run):
            break
    else:
        pytest.fail(f"no run of {MAX_ATTEMPTS} held real time, so none is a closed-loop run to compare with "
                    f"hil sim (is other real-time work sharing the CPU?):\n"
                    + "\n".join(_summary(r) for r in attempts), pytrace=False)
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
    assert not off, "real-time metrics off hil sim:\n" + "\n".join(off) + "\n" + _summary(run)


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

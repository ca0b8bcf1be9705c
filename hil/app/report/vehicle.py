"""The report's vehicle section: every controller on every ``vehicle-*`` scenario and drive cycle (fair gains),
judged against the drive's envelope, so a failure with the car attached is visible.

A sample is *envelope-limited* when the envelope-limited ideal drive of the same reference is
(:mod:`hil.analysis.ideal`: it follows the reference exactly unless the torque that takes is outside the
envelope every controller clamps to); the same for every controller of a scenario. Verdicts:

- ``vehicle-*``: after the first second, |speed error| <= 30 rpm wherever the envelope did not limit (and 0.3 s
  after it, for the controller to catch up), and within 2 % of the ideal drive's speed where it did;
- ``cycle-*``: the speed leaves the regulation's band (±2 km/h, ±1 s) only while the envelope limits (and up to
  3 s after it).

Drive cycles run whole (seconds each on the compiled path), or without ``full_cycles`` as the excerpts of
:data:`hil.cycles.DEMANDING_EXCERPTS` (each from a standstill through the cycle's most demanding part): on the
node path a whole cycle takes minutes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

#: tracking bound of the vehicle scenarios [rpm] and the settling margins after an envelope-limited stretch [s]
VEHICLE_BOUND_RPM = 30.0
VEHICLE_CATCH_UP_S = 0.3
VEHICLE_IDEAL_FRACTION = 0.02  # where the envelope limits: within 2 % of the ideal drive's speed
CYCLE_CATCH_UP_S = 3.0
KEEP = ("t", "speed", "speed_ref")


def vehicle_scenarios() -> list[str]:
    from hil.config import scenario_names

    return [s for s in scenario_names() if s.startswith(("vehicle-", "cycle-"))]


def scenario_for(name: str, full_cycles: bool):  # noqa: ANN201 (a Scenario)
    """The scenario a row of the section runs: a cycle as its demanding excerpt unless ``full_cycles``."""
    from hil.config import load_scenario
    from hil.cycles import DEMANDING_EXCERPTS, excerpt_scenario

    sc = load_scenario(name)
    if sc.cycle is None or full_cycles or sc.cycle not in DEMANDING_EXCERPTS:
        return sc
    return excerpt_scenario(sc, *DEMANDING_EXCERPTS[sc.cycle])


def envelope_limited(cfg, sig: dict) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """(ideal speed [rpm], envelope-limited flag) of the run's reference (:func:`hil.analysis.ideal.ideal_drive`)."""
    from hil.analysis.ideal import ideal_drive

    return ideal_drive(cfg, sig["t"], sig["speed_ref"], sig["grade"])


def _after(mask: np.ndarray, n: int) -> np.ndarray:
    """mask and the n samples after each True sample."""
    return np.convolve(mask.astype(float), np.ones(n + 1), mode="full")[: len(mask)] > 0.5


def judge(sc, cfg, sig: dict) -> dict:  # noqa: ANN001
    """The row of one run: tracking error, time outside the band, envelope-limited time, verdict and why."""
    t = sig["t"]
    dt = float(t[1] - t[0])
    ideal, limited = envelope_limited(cfg, sig)
    row = {"window_s": None, "envelope_limited_s": round(float(limited.sum() * dt), 3)}
    if sc.cycle is None:
        free = (t >= 1.0) & ~_after(limited, int(round(VEHICLE_CATCH_UP_S / dt)))
        err = np.abs(sig["speed"] - sig["speed_ref"])
        worst = float(err[free].max()) if free.any() else 0.0
        lim = (t >= 1.0) & limited
        off = float(np.max(np.abs(sig["speed"][lim] - ideal[lim]) / np.maximum(ideal[lim], 100.0))) if lim.any() else 0.0
        row.update(max_error_rpm=round(worst, 2), off_ideal_pct=round(100.0 * off, 2))
        row["pass"] = worst <= VEHICLE_BOUND_RPM and off <= VEHICLE_IDEAL_FRACTION
        row["why"] = (f"max speed error {worst:.1f} rpm where the envelope allows (bound {VEHICLE_BOUND_RPM:g}), "
                      f"{100.0 * off:.2f} % off the ideal where it limits (bound {100 * VEHICLE_IDEAL_FRACTION:g} %)")
        return row
    from hil.cycles import TOLERANCE_KMH, scenario_cycle, scenario_cycle_metrics, tolerance_band, vehicle_kmh

    m = scenario_cycle_metrics(sc, cfg, sig)
    cycle = scenario_cycle(sc, cfg)
    lo, hi = tolerance_band(cycle, t + sc.cycle_start_s)
    kmh = vehicle_kmh(sig["speed"], cfg)
    outside = (kmh < lo) | (kmh > hi)
    unexplained = outside & ~_after(limited, int(round(CYCLE_CATCH_UP_S / dt)))
    row.update(window_s=m["window_s"], speed_rms_error_kmh=m["speed_rms_error_kmh"],
               speed_max_error_kmh=m["speed_max_error_kmh"], time_outside_tolerance_s=m["time_outside_tolerance_s"],
               outside_unexplained_s=round(float(unexplained.sum() * dt), 3))
    row["pass"] = not unexplained.any()
    row["why"] = ("outside the band only where the envelope limits" if row["pass"] else
                  f"{row['outside_unexplained_s']:.2f} s outside the ±{TOLERANCE_KMH:g} km/h band where the "
                  f"envelope does not limit (first at t = {sc.cycle_start_s + t[unexplained][0]:.1f} s)")
    return row


def run_vehicle_job(job: tuple[str, str, str], gains_file: Path | None = None, full_cycles: bool = False
                    ) -> tuple[tuple[str, str, str], dict, dict, float]:
    """One (set, scenario, controller) run of the section (the signature of :func:`.runs.run_jobs`' jobs)."""
    from hil.app.report.runs import context
    from hil.app.sim import simulate

    set_name, name, ctrl = job
    cfg, gains, q, _label = context(gains_file)
    sc = scenario_for(name, full_cycles)
    t0 = time.perf_counter()
    sig = simulate(sc, ctrl, gains[set_name], cfg, q)
    elapsed = time.perf_counter() - t0
    row = judge(sc, cfg, sig)
    keep = {k: np.asarray(sig[k], dtype=np.float64) for k in KEEP}
    ideal, limited = envelope_limited(cfg, sig)
    keep["ideal"], keep["limited"] = ideal, limited.astype(np.float64)
    keep["t0"] = np.float64(sc.cycle_start_s)  # run time t is cycle time t0 + t
    return job, row, keep, elapsed


def run_section(out_dir: Path, controllers: tuple[str, ...], scenarios: list[str], *, full_cycles: bool,
                workers: int, progress: bool, gains_file: Path | None = None, set_name: str = "fair") -> dict:
    """Run and judge every scenario x controller, draw the figures: what :func:`.vehicle_view.section` and
    report.json state (rows, figures, timing)."""
    import functools

    from hil.app.report import vehicle_view
    from hil.app.report.runs import run_jobs

    t0 = time.perf_counter()
    jobs = [(set_name, s, c) for s in scenarios for c in controllers]
    if progress and jobs:
        print(f"report: vehicle section, {len(jobs)} runs ({len(scenarios)} scenarios x {len(controllers)} "
              f"controllers, {set_name} gains, cycles {'whole' if full_cycles else 'as excerpts'})", flush=True)
    runs = run_jobs(jobs, workers, progress, gains_file,
                    job_fn=functools.partial(run_vehicle_job, full_cycles=full_cycles))
    order = [(s, c) for s in scenarios for c in controllers]
    by_sc = {(s, c): runs[(set_name, s, c)] for s, c in order}
    rows = {k: by_sc[k][0] for k in order}
    figures = vehicle_view.make_figures(out_dir, by_sc, scenarios, controllers, full_cycles) if jobs else []
    return {"rows": rows, "figures": figures, "full_cycles": full_cycles, "set": set_name,
            "seconds": time.perf_counter() - t0, "per_run_s": {f"{s}/{c}": by_sc[(s, c)][2] for s, c in order}}


def section_json(part: dict) -> dict:
    """report.json's ``vehicle`` object: {scenario: {controller: row}}, plus what was run."""
    out: dict = {}
    for (scen, ctrl), row in part["rows"].items():
        out.setdefault(scen, {})[ctrl] = row
    return {"gains": part["set"], "full_cycles": part["full_cycles"], "runs": out,
            "all_pass": all(r["pass"] for r in part["rows"].values()),
            "figures": [f for f, _ in part["figures"]]}

"""`hil sim` on a cycle scenario: the ``energy`` object, its text line, and what ``--out`` writes for it.

``--out DIR`` gains ``energy.json`` (the ``energy`` object and the ledger's check), ``energy_series.npz`` (the
kernel's energy integrals [J], DC-link voltage, battery current and SOC every 100 ms) and three figures
(:mod:`hil.app.energy_figures`): ``cycle_speed.png`` (speed against the cycle and its +-2 km/h, +-1 s band),
``operating_points.png`` (the run's torque-speed points on the envelope over the motor + inverter
efficiency map), ``energy_flows.png`` (battery to wheels and losses, and their course over the cycle).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.energy import energy_summary
from hil.config import PlantConfig, Scenario
from hil.node.plant_model import PlantModel
from hil.record.outputs import atomic_json, atomic_write


def cycle_energy(model: PlantModel, distance_km: float) -> dict[str, Any]:
    """``{"energy": ..., "ledger": ...}`` of a finished run (:func:`hil.analysis.energy.energy_summary`)."""
    return energy_summary(model.plant, distance_km, model.soc_start, model.x0)


def format_energy(summary: dict[str, Any]) -> str:
    e, led = summary["energy"], summary["ledger"]
    losses = ", ".join(f"{k} {v:.1f}" for k, v in e["losses_wh"].items())
    road = ", ".join(f"{k} {v:.1f}" for k, v in e["road_wh"].items())
    soc = ("" if e["soc_start"] is None else f"; SOC {e['soc_start']:.4f} -> {e['soc_end']:.4f}")
    return (f"  energy: battery {e['battery_wh']:.1f} Wh ({e['wh_per_km']} Wh/km), regen {e['regen_wh']:.1f} Wh, "
            f"wheels {e['wheel_wh']:.1f} Wh{soc}\n"
            f"  losses Wh: {losses}; road Wh: {road}\n"
            f"  ledger: battery = losses + wheels + stored in the drive {led['stored_drive_wh']:.3f} Wh "
            f"(the wheels' include the car's kinetic energy {led['car_kinetic_wh']:.3f} Wh), residual "
            f"{led['residual_wh']:.4f} Wh ({led['residual_pct']} % of the battery's)")


def series_with_soc(model: PlantModel) -> dict[str, np.ndarray]:
    """The energy series with the state of charge (NaN on a supply)."""
    series = model.energy_series()
    d = model.plant.drive[0]
    if d["battery"] > 0.5:
        series["soc"] = d["soc0"] - series["q_bat"] / d["q_as"]
    else:
        series["soc"] = np.full_like(series["t"], np.nan)
    return series


def write_energy_outputs(out: Path, scenario: Scenario, cfg: PlantConfig, signals: dict[str, np.ndarray],
                         model: PlantModel, summary: dict[str, Any]) -> list[Path]:
    """energy.json, energy_series.npz and the three figures under ``out``; returns their paths."""
    from hil.app.energy_figures import write_figures

    series = series_with_soc(model)
    paths = [atomic_json(out / "energy.json", summary),
             atomic_write(out / "energy_series.npz", lambda f: np.savez_compressed(f, **series))]
    return paths + write_figures(out, scenario, cfg, signals, series, summary)


def cycle_scenario(cycle: str, seconds: float | None = None) -> Scenario:
    """The ``cycle-NAME`` scenario, or its first ``seconds``."""
    from hil.config import load_scenario

    sc = load_scenario(f"cycle-{cycle}")
    if seconds is None or seconds >= sc.duration_s:
        return sc
    return Scenario.model_validate({**sc.model_dump(), "name": f"{sc.name}-first-{seconds:g}s",
                                    "duration_s": float(seconds)})


def run_cycle_energy(cfg: PlantConfig, cycle: str, controller: str = "smc-smdo",
                     seconds: float | None = None) -> dict[str, Any]:
    """`hil sim` of ``cycle-NAME`` (or its first ``seconds``) with ``controller`` (fair gains): its ``cycle``
    metrics and energy summary."""
    from hil.app.sim import simulate_nodes
    from hil.config import gain_set
    from hil.cycles import scenario_cycle_metrics

    sc = cycle_scenario(cycle, seconds)
    signals, plant, _ctrl = simulate_nodes(sc, controller, gain_set(None)[1], cfg)
    metrics = scenario_cycle_metrics(sc, cfg, signals)
    return {"scenario": sc.name, "cycle": metrics, **cycle_energy(plant.model, metrics["distance_km"])}


def fastsim_comparison(cfg: PlantConfig, cycle: str, controller: str = "smc-smdo",
                       seconds: float | None = None) -> dict[str, Any]:
    """Our run and FASTSim's on the same cycle (or first ``seconds``), side by side by component."""
    from hil.analysis.fastsim_compare import compare, run_fastsim

    ours = run_cycle_energy(cfg, cycle, controller, seconds)
    theirs = run_fastsim(cfg, cycle, seconds)
    return {**ours, "fastsim": theirs,
            "rows": compare(ours["energy"], ours["ledger"], theirs, cfg.vehicle.gear_efficiency)}

"""The figures of a cycle run's energy (``hil sim cycle-NAME --out DIR``): speed against the cycle with its
tolerance band, the operating points on the torque-speed envelope over the efficiency map, energy flows."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.efficiency import efficiency_map, envelope_curves
from hil.config import PlantConfig, Scenario
from hil.cycles import load_cycle, tolerance_band
from hil.plant.loads.vehicle import speed_kmh
from hil.record.outputs import atomic_write

LOSS_KEYS = ("copper", "iron", "inverter", "gear", "friction")
ROAD_KEYS = ("aero", "rolling", "grade")
WH = 3600.0


def _save(fig: Any, path: Path) -> Path:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    return path


def _labelled(fig: Any, ax: Any, xlabel: str, ylabel: str, title: str) -> Any:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def speed_figure(plt: Any, scenario: Scenario, cfg: PlantConfig, signals: dict[str, np.ndarray]) -> Any:
    cycle = load_cycle(scenario.cycle, cfg)
    t = signals["t"]
    lo, hi = tolerance_band(cycle, t)
    v = speed_kmh(cfg, signals["speed"] * (2.0 * math.pi / 60.0))
    fig, ax = plt.subplots(figsize=(11, 4))
    step = max(1, len(t) // 20000)
    ax.fill_between(t[::step], lo[::step], hi[::step], color="0.85", label="tolerance band ±2 km/h, ±1 s")
    ax.plot(cycle.t_s, cycle.speed_kmh, color="0.3", lw=0.8, label=f"cycle {cycle.name}")
    ax.plot(t[::step], v[::step], color="tab:blue", lw=0.8, label="vehicle (hil sim)")
    return _labelled(fig, ax, "t [s]", "vehicle speed [km/h]", f"{scenario.name}: speed against the cycle")


def operating_points_figure(plt: Any, scenario: Scenario, cfg: PlantConfig, signals: dict[str, np.ndarray],
                            vdc_v: float) -> Any:
    speed, torque = signals["speed"], signals["torque"]
    n_max = max(1000.0, float(np.max(np.abs(speed))) * 1.15)
    speeds = np.linspace(0.0, n_max, 61)
    mot, brk = envelope_curves(cfg, speeds, vdc_v)
    t_max = float(np.max(mot)) * 1.05
    torques = np.linspace(-t_max, t_max, 61)
    eta = efficiency_map(cfg, speeds, torques, vdc_v)
    fig, ax = plt.subplots(figsize=(8, 6))
    levels = [0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.99]
    cs = ax.contourf(speeds, torques, eta, levels=levels, cmap="viridis", extend="both")
    fig.colorbar(cs, ax=ax, label="efficiency, motor + inverter (copper, iron, inverter)")
    ax.plot(speeds, mot, "k-", lw=1.2, label=f"envelope at {vdc_v:.0f} V, I_max {cfg.inverter.i_max_a:g} A")
    ax.plot(speeds, brk, "k-", lw=1.2)
    step = max(1, len(speed) // 5000)
    ax.plot(speed[::step], torque[::step], ".", color="tab:red", ms=1.5, alpha=0.4,
            label="operating points (every %d ms)" % step)
    return _labelled(fig, ax, "motor speed [rpm]", "torque [N·m]",
                     f"{scenario.name}: operating points on the torque-speed envelope")


def flows_figure(plt: Any, scenario: Scenario, series: dict[str, np.ndarray], summary: dict[str, Any]) -> Any:
    e = summary["energy"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1.1, 1.5]})
    names = ["battery (net)", "regen (into it)", *LOSS_KEYS, "wheels (net)", *ROAD_KEYS]
    values = [e["battery_wh"], e["regen_wh"], *(e["losses_wh"][k] for k in LOSS_KEYS), e["wheel_wh"],
              *(e["road_wh"][k] for k in ROAD_KEYS)]
    colours = ["tab:blue", "tab:green", *["tab:orange"] * len(LOSS_KEYS), "tab:purple", *["tab:gray"] * 3]
    ax1.barh(names[::-1], values[::-1], color=colours[::-1])
    for y, v in enumerate(values[::-1]):
        ax1.text(v, y, f" {v:.1f}", va="center", fontsize=7)
    ax1.set_xlabel("energy [Wh]")
    ax1.set_title("battery = losses + wheels (+ stored)")
    t = series["t"]
    for key, colour in (("battery", "tab:blue"), ("regen", "tab:green"), ("wheel", "tab:purple")):
        ax2.plot(t, series[key] / WH, color=colour, label=key)
    for key in LOSS_KEYS:
        ax2.plot(t, series[key] / WH, lw=0.8, label=key)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("cumulative energy [Wh]")
    ax2.set_title(f"{scenario.name}: energy flows over the cycle")
    ax2.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def write_figures(out: Path, scenario: Scenario, cfg: PlantConfig, signals: dict[str, np.ndarray],
                  series: dict[str, np.ndarray], summary: dict[str, Any]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    vdc = float(np.median(series["vdc"][1:])) if len(series["vdc"]) > 1 else cfg.inverter.vdc_v
    figs = {"cycle_speed.png": speed_figure(plt, scenario, cfg, signals),
            "operating_points.png": operating_points_figure(plt, scenario, cfg, signals, vdc),
            "energy_flows.png": flows_figure(plt, scenario, series, summary)}
    paths = []
    for name, fig in figs.items():
        paths.append(_save(fig, out / name))
        plt.close(fig)
    return paths

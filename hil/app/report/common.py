"""What the report's parts share: the two gain sets, the results of one report, and cell formatting."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

SETS = ("paper", "fair")
SET_LABEL = {"paper": "paper-style", "fair": "fair (Ms <= 1.6)"}


@dataclass
class ReportData:
    """Everything one report states: the runs (``(set, scenario, controller) -> (metrics, signals,
    seconds)``), what was run, the gain sets, the paper's table, the computed facts and loop margins."""

    runs: dict
    scenarios: list[str]
    controllers: tuple[str, ...]
    gains: dict
    table2: list[dict]
    facts: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    figures: list[tuple[str, str]] = field(default_factory=list)
    quantisation: str = ""
    speed_step: str = "paper-speed-step"
    timing: dict[str, Any] = field(default_factory=dict)
    robustness: dict[str, Any] | None = None  # the paper-robustness sweep's summary (hil.app.report.robustness)
    robustness_md: str = ""
    vehicle: dict[str, Any] = field(default_factory=dict)  # the vehicle section (.vehicle.run_section)
    vehicle: dict[str, Any] = field(default_factory=dict)  # the vehicle section (.vehicle.run_section)

    def metric(self, set_name: str, scenario: str, ctrl: str, key: str) -> float | None:
        run = self.runs.get((set_name, scenario, ctrl))
        return None if run is None else run[0].get(key)

    def signals(self, set_name: str, scenario: str, ctrl: str) -> dict | None:
        run = self.runs.get((set_name, scenario, ctrl))
        return None if run is None else run[1]

    def paper_value(self, key: str, ctrl: str) -> float | None:
        return next((r["paper"].get(ctrl) for r in self.table2 if r["metric"] == key), None)


def fmt(v: float | None, unit: str = "") -> str:
    if v is None:
        return "—"
    if unit in ("s",):
        return f"{v:.3f}"
    if unit in ("rpm", "%"):
        return f"{v:.1f}" if abs(v) >= 10 else f"{v:.2f}"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def num(x: Any) -> float | None:
    """A finite float, or None (JSON has no inf/nan)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def load_step_text(scenario: Any, t: float) -> str:
    """'20 → 40 N·m' for the load step of ``scenario`` at ``t`` (from its load_torque events)."""
    before = [p.nm for p in scenario.load_torque if p.t < t - 1e-9]
    at = next((p.nm for p in scenario.load_torque if abs(p.t - t) < 1e-9), None)
    if at is None:
        return "load step"
    return f"{before[-1] if before else 0:g} → {at:g} N·m"


def param_change_text(scenario: Any, cfg: Any) -> str:
    """'J ×2, Rs ×1.5, flux −10 % at 1 s' for the parameter events of ``scenario`` against the plant config."""
    nominal = {"inertia_kgm2": ("J", cfg.mechanics.inertia_kgm2), "rs_ohm": ("Rs", cfg.motor.rs_ohm),
               "flux_wb": ("flux", cfg.motor.flux_wb), "vdc_v": ("Vdc", cfg.inverter.vdc_v)}
    parts = []
    for ev in scenario.params:
        changes = []
        for key, (name, value0) in nominal.items():
            value = getattr(ev, key)
            if value is None:
                continue
            f = value / value0
            changes.append(f"{name} ×{f:g}" if f >= 1 else f"{name} {100 * (f - 1):+.0f} %".replace("-", "−"))
        parts.append(", ".join(changes) + f" at {ev.t:g} s")
    return "; ".join(parts)

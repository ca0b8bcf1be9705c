"""Standard drive cycles (config/cycles/, extracted once by tools/extract_cycles.py) and the WLTC rules.

A cycle is the vehicle speed over time at 1 Hz. ``wltc`` is resolved for the configured vehicle as UN GTR 15
does: the class by power-to-mass ratio (rated power / mass, and for class 3 the maximum speed), then the
downscaling factor from the power the cycle's most demanding point needs (road load f0 + f2 v^2 from the
vehicle model, 1.03 m v a), applied to the phase the class names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import numpy as np

from hil.config import CONFIG_DIR, PlantConfig, Scenario, read_yaml
from hil.errors import ConfigError

CYCLE_DIR = CONFIG_DIR / "cycles"
TOLERANCE_KMH = 2.0  # GTR 15 / 40 CFR 86.115: +-2 km/h ...
TOLERANCE_S = 1.0  # ... and +-1 s
#: cycle -> (start [s], duration [s]): one excerpt of each cycle from a standstill through its most demanding
#: part for the default car (where an ideal driver is envelope-limited: UDDS at 193-197 s, WLTC class 2's
#: extra-high phase at 1569-1589 s, NEDC's 100 -> 120 km/h at 1100-1126 s; HWFET never is, and its power peaks
#: at 301 and 746 s would need the whole cycle: its first acceleration to 80 km/h). The suite and the report
#: drive these where the whole cycles cost too much (README "Vehicle acceptance").
DEMANDING_EXCERPTS = {"udds": (163.0, 60.0), "hwfet": (2.0, 120.0), "wltc": (1478.0, 130.0), "nedc": (799.0, 330.0)}


@dataclass(frozen=True)
class DriveCycle:
    name: str
    t_s: np.ndarray
    speed_kmh: np.ndarray
    source: str
    note: str = ""

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def speed_at(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.t_s, self.speed_kmh)


def cycle_names() -> list[str]:
    return sorted(p.stem for p in CYCLE_DIR.glob("*.csv")) + ["wltc"]


def load_cycle(name: str, cfg: PlantConfig | None = None) -> DriveCycle:
    """A cycle by name (``udds``, ``wltc_class3b`` ...); ``wltc`` picks the class and downscaling for ``cfg``."""
    if name == "wltc":
        if cfg is None:
            raise ConfigError("cycle wltc needs the plant configuration to pick its class")
        return wltc_for(cfg)
    path = CYCLE_DIR / f"{name}.csv"
    if not path.exists():
        raise ConfigError(f"unknown cycle {name!r} (known: {', '.join(cycle_names())})")
    lines = path.read_text(encoding="utf-8").splitlines()
    source = next((ln[len("# source:"):].strip() for ln in lines if ln.startswith("# source:")), "")
    rows = [ln for ln in lines if ln and not ln.startswith("#")]
    if not rows or rows[0] != "t_s,speed_kmh":
        raise ConfigError(f"{path.name}: expected the header t_s,speed_kmh")
    try:
        data = np.array([[float(x) for x in ln.split(",")] for ln in rows[1:]])
    except ValueError as exc:
        raise ConfigError(f"{path.name}: {exc}") from None
    return DriveCycle(name, data[:, 0], data[:, 1], source)


def _wltc_meta() -> dict:
    return read_yaml(CYCLE_DIR / "wltc.yaml")


def power_to_mass(cfg: PlantConfig) -> float:
    return cfg.motor.rated_power_w / cfg.vehicle.mass_kg


def wltc_class(cfg: PlantConfig, v_max_kmh: float) -> str:
    """The WLTC class GTR 15 assigns: by PMR (W/kg), class 3 split by the vehicle's maximum speed."""
    pmr = power_to_mass(cfg)
    for name, meta in sorted(_wltc_meta().items()):
        lo, hi = meta["pmr_limits_w_per_kg"]
        vlo, vhi = meta["velocity_limits_kmh"]
        if lo < pmr <= hi and vlo <= v_max_kmh < vhi:
            return name
    raise ConfigError(f"no WLTC class for PMR {pmr:.1f} W/kg and v_max {v_max_kmh:.0f} km/h")


def downscale_factor(cfg: PlantConfig, meta: dict, v_max_kmh: float) -> tuple[float, float]:
    """(f_dsc, r_max) of GTR 15 Annex 1 section 8: r_max = P(t_peak) / P_rated; f_dsc = a1 r_max + b1."""
    ds = meta.get("downscale")
    if not ds:
        return 0.0, 0.0
    veh = cfg.vehicle
    _, v, a = ds["p_max_values"]
    f0 = veh.rolling_coeff * veh.mass_kg * veh.gravity_ms2  # N
    f2 = 0.5 * veh.air_density_kgm3 * veh.drag_coeff * veh.frontal_area_m2 / 3.6**2  # N/(km/h)^2
    p_kw = (f0 * v + f2 * v**3 + 1.03 * veh.mass_kg * v * a) / 3600.0
    r_max = p_kw * 1e3 / cfg.motor.rated_power_w
    coeffs = ds["factor_coeffs"]
    if isinstance(coeffs[0], (list, type(None))):  # one set per side of v_max_split
        coeffs = coeffs[1] if v_max_kmh > ds.get("v_max_split", math.inf) else coeffs[0]
    if coeffs is None:
        return 0.0, r_max
    r0, a1, b1 = coeffs
    f = round(a1 * r_max + b1, 3) if r_max >= r0 else 0.0
    return (f if f > 0.01 else 0.0), r_max


def downscale(speed_kmh: np.ndarray, phases: list[int], f_dsc: float) -> np.ndarray:
    """GTR 15 Annex 1 8.2: accelerations up to the peak scaled by (1 - f_dsc), decelerations after it to land."""
    v = speed_kmh.astype(float).copy()
    start, peak, end = phases
    acc = np.diff(speed_kmh, append=speed_kmh[-1])
    for t in range(start + 1, peak + 1):
        v[t] = v[t - 1] + acc[t - 1] * (1.0 - f_dsc)
    corr = (v[peak] - speed_kmh[end]) / (speed_kmh[peak] - speed_kmh[end])
    for t in range(peak + 1, end):
        v[t] = v[t - 1] + acc[t - 1] * corr
    return np.round(v, 1)


def wltc_for(cfg: PlantConfig, v_max_kmh: float = 130.0) -> DriveCycle:
    name = wltc_class(cfg, v_max_kmh)
    meta = _wltc_meta()[name]
    base = load_cycle(name)
    f_dsc, r_max = downscale_factor(cfg, meta, v_max_kmh)
    speed = downscale(base.speed_kmh, meta["downscale"]["phases"], f_dsc) if f_dsc > 0 else base.speed_kmh
    note = (f"{name} for PMR {power_to_mass(cfg):.1f} W/kg ({cfg.motor.rated_power_w / 1e3:g} kW rated, "
            f"{cfg.vehicle.mass_kg:g} kg); r_max {r_max:.2f}: "
            + (f"downscaled by f_dsc {f_dsc:.3f}" if f_dsc > 0 else "no downscaling"))
    return DriveCycle("wltc", base.t_s, speed, base.source, note)


def tolerance_band(cycle: DriveCycle, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [km/h] at t: the cycle's min/max over [t - 1 s, t + 1 s] -+ 2 km/h."""
    offsets = np.linspace(-TOLERANCE_S, TOLERANCE_S, 21)
    window = cycle.speed_at(np.clip(t[:, None] + offsets[None, :], cycle.t_s[0], cycle.t_s[-1]))
    return window.min(axis=1) - TOLERANCE_KMH, window.max(axis=1) + TOLERANCE_KMH


def cycle_metrics(cycle: DriveCycle, t: np.ndarray, speed_kmh: np.ndarray) -> dict[str, object]:
    """name, rms/max speed error vs the cycle, time outside the tolerance band, distance driven."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    err = speed_kmh - cycle.speed_at(t)
    lo, hi = tolerance_band(cycle, t)
    outside = (speed_kmh < lo) | (speed_kmh > hi)
    return {"name": cycle.name, "class": cycle.note or None,
            "speed_rms_error_kmh": round(float(np.sqrt(np.mean(err**2))), 4),
            "speed_max_error_kmh": round(float(np.max(np.abs(err))), 4),
            "time_outside_tolerance_s": round(float(outside.sum() * dt), 3),
            "distance_km": round(float(np.sum(speed_kmh) * dt / 3600.0), 4)}


def motor_rpm(speed_kmh: np.ndarray, cfg: PlantConfig) -> np.ndarray:
    veh = cfg.vehicle
    return speed_kmh / 3.6 * veh.gear_ratio / veh.wheel_radius_m * 60.0 / (2.0 * math.pi)


def vehicle_kmh(speed_rpm: np.ndarray, cfg: PlantConfig) -> np.ndarray:
    """The car's speed [km/h] at motor speed ``speed_rpm``, through the gear and the wheel radius."""
    veh = cfg.vehicle
    return speed_rpm * (2.0 * math.pi / 60.0) * veh.wheel_radius_m / veh.gear_ratio * 3.6


def scenario_cycle(scenario: Scenario, cfg: PlantConfig) -> DriveCycle:
    """The drive cycle of a cycle scenario, its excerpt checked: ``[cycle_start_s, cycle_start_s + duration_s]``
    lies inside the cycle and starts at a standstill of the cycle (the plant starts at rest)."""
    if scenario.cycle is None:
        raise ConfigError(f"scenario {scenario.name}: not a drive-cycle scenario")
    cycle = load_cycle(scenario.cycle, cfg)
    t0, end = scenario.cycle_start_s, scenario.cycle_start_s + scenario.duration_s
    if end > cycle.duration_s + 1e-9:
        raise ConfigError(f"scenario {scenario.name}: cycle_start_s {t0:g} + duration_s {scenario.duration_s:g} "
                          f"= {end:g} s is past the end of cycle {scenario.cycle} ({cycle.duration_s:g} s)")
    v0 = float(cycle.speed_at(np.array([t0]))[0])
    if v0 != 0.0:
        stops = cycle.t_s[cycle.speed_kmh == 0.0]
        before, after = stops[stops < t0], stops[stops > t0]
        near = ", ".join(f"{x:g}" for x in (before[-1:].tolist() + after[:1].tolist()))
        raise ConfigError(f"scenario {scenario.name}: cycle_start_s {t0:g}: cycle {scenario.cycle} is at "
                          f"{v0:.1f} km/h there; an excerpt starts at a standstill (nearest: {near} s)")
    return cycle


def excerpt_scenario(scenario: Scenario, start_s: float, duration_s: float) -> Scenario:
    """``scenario`` (a cycle scenario) cut to the stretch [start_s, start_s + duration_s] of its cycle."""
    return Scenario.model_validate({**scenario.model_dump(), "name": f"{scenario.name}@{start_s:g}+{duration_s:g}",
                                    "cycle_start_s": start_s, "duration_s": duration_s})


def scenario_cycle_metrics(scenario: Scenario, cfg: PlantConfig, signals: dict[str, np.ndarray]) -> dict[str, object]:
    """cycle_metrics of a cycle scenario's run (its excerpt: run time t is cycle time cycle_start_s + t), from
    the recorded motor speed (km/h through the gear); ``window_s`` names the cycle's stretch driven."""
    cycle = scenario_cycle(scenario, cfg)
    speed_kmh = vehicle_kmh(signals["speed"], cfg)
    t0 = scenario.cycle_start_s
    return {**cycle_metrics(cycle, signals["t"] + t0, speed_kmh),
            "window_s": [t0, round(t0 + scenario.duration_s, 6)]}

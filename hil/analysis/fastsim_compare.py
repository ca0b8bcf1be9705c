"""Cross-check against NREL FASTSim (PyPI ``fastsim``, a test extra): the same car on the same cycle.

FASTSim's battery-electric Renault Zoe ZE50 R135 (one of the vehicles it ships) gets our mass, drag area,
rolling resistance and wheel radius; no wheel inertia and no auxiliary load (our car has neither); the rest
(its motor + inverter efficiency map, its 0.92 transmission, its battery) stays FASTSim's. Both simulate the
cycle (or the same first seconds of it): FASTSim at its 1 s steps on the trace, we with the driver robot on
the bus in 50 us substeps. Both ledgers close, so the battery difference is exactly the sum of the component
differences in :func:`compare` (wheels, transmission, motor + inverter, our shaft friction and stored
energy, FASTSim's friction brakes).
"""

from __future__ import annotations

import math
from typing import Any

from hil.config import PlantConfig
from hil.errors import ConfigError

FASTSIM_VEHICLE = "2022_Renault_Zoe_ZE50_R135.yaml"
FASTSIM_CYCLES = {"udds": "udds.csv", "hwfet": "hwfet.csv"}
WH = 3600.0


def _fastsim() -> Any:
    try:
        import fastsim
    except ImportError:
        raise ConfigError("the FASTSim cross-check needs PyPI fastsim (pip install -e '.[test]')") from None
    return fastsim


def vehicle_dict(cfg: PlantConfig) -> dict[str, Any]:
    """FASTSim's shipped BEV with our mass, Cd, A, Cr and wheel radius (as its own dict)."""
    fsim = _fastsim()
    d = fsim.Vehicle.from_resource(FASTSIM_VEHICLE).to_dict()
    v = cfg.vehicle
    d["mass_kilograms"] = v.mass_kg
    ch = d["chassis"]
    ch.update({"drag_coef": v.drag_coeff, "frontal_area_square_meters": v.frontal_area_m2,
               "wheel_rr_coef": v.rolling_coeff, "wheel_radius_meters": v.wheel_radius_m,
               "wheel_inertia_kilogram_square_meters": 0.0})
    d["pwr_aux_base_watts"] = 0.0
    return d


def run_fastsim(cfg: PlantConfig, cycle: str, seconds: float | None = None) -> dict[str, float]:
    """FASTSim's energies [Wh] on ``cycle`` (udds, hwfet), optionally only its first ``seconds``."""
    fsim = _fastsim()
    if cycle not in FASTSIM_CYCLES:
        raise ConfigError(f"FASTSim cross-check: no FASTSim cycle for {cycle!r} (known: {', '.join(FASTSIM_CYCLES)})")
    cyc = fsim.Cycle.from_resource(FASTSIM_CYCLES[cycle]).to_dict()
    if seconds is not None:
        n = int(math.floor(seconds)) + 1
        cyc = {k: (val[:n] if isinstance(val, list) else val) for k, val in cyc.items()}
    sd = fsim.SimDrive(fsim.Vehicle.from_dict(vehicle_dict(cfg)), fsim.Cycle.from_dict(cyc))
    sd.walk()
    out = sd.to_dict()["veh"]
    state, bev = out["state"], out["pt_type"]["BEV"]
    res = bev["res"]
    t = res["history"]["pwr_out_electrical_watts"]
    dt = out["history"]["time_seconds"]
    regen = -sum(min(p, 0.0) * (dt[i] - dt[i - 1]) for i, p in enumerate(t) if i > 0)
    return {"battery": res["state"]["energy_out_electrical_joules"] / WH, "regen": regen / WH,
            "wheel": state["energy_tractive_joules"] / WH, "aero": state["energy_drag_joules"] / WH,
            "rolling": state["energy_rr_joules"] / WH, "grade": state["energy_ascent_joules"] / WH,
            "transmission": bev["transmission"]["state"]["energy_loss_joules"] / WH,
            "motor_inverter": bev["em"]["state"]["energy_loss_joules"] / WH,
            "brakes": state["energy_brake_joules"] / WH, "battery_internal": res["state"]["energy_loss_joules"] / WH,
            "distance_km": out["history"]["dist_meters"][-1] / 1000.0}


def compare(ours: dict[str, Any], ledger_check: dict[str, Any], theirs: dict[str, float],
            gear_eta: float) -> list[dict[str, Any]]:
    """Rows (component, hil-ev Wh, FASTSim Wh, difference Wh, why): the components first, then the battery,
    whose difference is their sum (both ledgers close). ``ours`` is the ``energy`` object of `hil sim`,
    ``ledger_check`` its ledger (energy.json)."""
    lo = ours["losses_wh"]
    motor_inv = lo["copper"] + lo["iron"] + lo["inverter"]
    stored = ledger_check["stored_drive_wh"] + ledger_check["residual_wh"]
    rows = [
        ("wheels (net tractive)", ours["wheel_wh"], theirs["wheel"],
         "the same road load; we follow the trace with a driver robot (within the band), FASTSim meets it "
         "at 1 s steps"),
        ("  of which aero", ours["road_wh"]["aero"], theirs["aero"],
         "0.5 rho Cd A v^3 on each side's speed; FASTSim's drag power is ~2.3 % below it at its own speeds and "
         "stated rho (measured on its history, not traced further)"),
        ("  of which rolling", ours["road_wh"]["rolling"], theirs["rolling"], "Cr m g v on each side's speed"),
        ("gear / transmission loss", lo["gear"], theirs["transmission"],
         f"our gear eta {gear_eta:g} both ways; FASTSim's Zoe transmission 0.92"),
        ("motor + inverter losses", motor_inv, theirs["motor_inverter"],
         "ours: the paper's machine (Rs 0.48 ohm copper, iron, IGBT inverter); FASTSim: the Zoe's efficiency map"),
        ("shaft friction", lo["friction"], 0.0, "our rotor + coupling B w^2; FASTSim has none"),
        ("friction brakes", 0.0, theirs["brakes"], "our car brakes with the machine only"),
        ("stored in the drive + ledger residual", stored, 0.0, "rotor and windings at the end; integration"),
    ]
    out = [{"component": c, "hil_ev_wh": round(a, 2), "fastsim_wh": round(b, 2), "difference_wh": round(a - b, 2),
            "why": why} for c, a, b, why in rows]
    parts = [r for r in out if not r["component"].startswith("  ")]
    out.append({"component": "battery (net, terminals)", "hil_ev_wh": round(ours["battery_wh"], 2),
                "fastsim_wh": round(theirs["battery"], 2),
                "difference_wh": round(ours["battery_wh"] - theirs["battery"], 2),
                "why": f"the sum of the differences above: {sum(r['difference_wh'] for r in parts):.2f} Wh"})
    out.append({"component": "regenerated (into the battery)", "hil_ev_wh": round(ours["regen_wh"], 2),
                "fastsim_wh": round(theirs["regen"], 2), "difference_wh": round(ours["regen_wh"] - theirs["regen"], 2),
                "why": "our machine's braking envelope and losses against the Zoe's map and regen limits"})
    return out

"""The energy ledger of a run: where the battery's energy went, from the plant kernel's integrals.

The kernel integrates every flow in its electrical substeps (:mod:`hil.plant.state`); here they are only
summed and checked. For a run from state ``x0`` to the plant's state now:

    battery (net, at its terminals)  =  copper + iron + inverter              (the drive)
                                      + friction + load                       (the shaft)
                                      + d(magnetic) + d(rotor kinetic)        (what the drive stores)
    load (the car)                    =  gear + wheel
    wheel                             =  aero + rolling + grade + d(car kinetic)

``residual`` is what the first line misses (the substeps' trapezoidal integration error); the battery's own
R I^2 sits behind its terminals (it is in the state of charge, not in the ledger). Every braking joule that
reaches the battery is in ``regen``: the car has no friction brakes in the model, the machine brakes it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.plant import state
from hil.plant.system import Plant, magnetic_energy

WH = 3600.0


def stored_energy(plant: Plant, x: np.ndarray) -> dict[str, float]:
    """Energy [J] the drive stores in state ``x``: the windings' field, the rotor, the car (when attached)."""
    m = plant.machine[0]
    w = float(x[state.X_W])
    car = 0.0
    if plant.load == "vehicle":
        lp = plant.load_params[0]
        v = w * float(lp["rw"]) / float(lp["gear"])
        car = 0.5 * float(lp["mass"]) * v * v
    return {"magnetic": float(magnetic_energy(x[state.X_ID], x[state.X_IQ], m["ld"], m["lq"])),
            "rotor": 0.5 * float(m["j"]) * w * w, "car": car}


def ledger(plant: Plant, x0: np.ndarray | None = None) -> dict[str, float]:
    """The ledger [J] since state ``x0`` (default: a plant at rest with nothing integrated)."""
    x0 = np.zeros(state.NX) if x0 is None else x0
    e = plant.energies()
    s1, s0 = stored_energy(plant, plant.x), stored_energy(plant, x0)
    d_stored = {k: s1[k] - s0[k] for k in s1}
    drive = e["copper"] + e["iron"] + e["inverter"] + e["friction"] + e["load"]
    out = dict(e)
    out.update({f"stored_{k}": v for k, v in d_stored.items()})
    out["residual"] = e["battery"] - drive - d_stored["magnetic"] - d_stored["rotor"]
    out["wheel_residual"] = e["wheel"] - e["aero"] - e["rolling"] - e["grade"] - d_stored["car"]
    return out


def energy_summary(plant: Plant, distance_km: float, soc_start: float | None,
                   x0: np.ndarray | None = None) -> dict[str, Any]:
    """The ``energy`` object of ``hil sim --json`` (Wh, SOC) and, beside it, the ledger's check."""
    led = ledger(plant, x0)
    wh = {k: v / WH for k, v in led.items()}
    battery = wh["battery"]
    energy = {
        "battery_wh": round(battery, 3),
        "wh_per_km": round(battery / distance_km, 2) if distance_km > 0 else None,
        "regen_wh": round(wh["regen"], 3),
        "wheel_wh": round(wh["wheel"] if plant.load == "vehicle" else wh["load"], 3),
        "losses_wh": {k: round(wh[k], 3) for k in ("copper", "iron", "inverter", "gear", "friction")},
        "road_wh": {"aero": round(wh["aero"], 3), "rolling": round(wh["rolling"], 3),
                    "grade": round(wh["grade"], 3)},
        "soc_start": None if soc_start is None else round(soc_start, 5),
        "soc_end": None if plant.soc is None else round(plant.soc, 5),
    }
    check = {"stored_drive_wh": round(wh["stored_magnetic"] + wh["stored_rotor"], 4),
             "car_kinetic_wh": round(wh["stored_car"], 4),
             "residual_wh": round(wh["residual"], 4),
             "residual_pct": round(100.0 * led["residual"] / abs(led["battery"]), 4)
             if led["battery"] else None,
             "battery_internal_wh": round(wh["battery_internal"], 3)}
    return {"energy": energy, "ledger": check}


def residual_share(plant: Plant, x0: np.ndarray | None = None) -> float:
    """|residual| / |battery energy| of the ledger (NaN before any energy flowed)."""
    led = ledger(plant, x0)
    return abs(led["residual"]) / abs(led["battery"]) if led["battery"] else math.nan

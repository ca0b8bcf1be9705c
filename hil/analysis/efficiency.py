"""The drive's steady efficiency map, motor + inverter, over its torque-speed envelope.

At each (speed, torque) inside the envelope the operating point is what the inverter firmware commands
(:func:`hil.plant.envelope.current_refs`: MTPA, field weakening at the DC link); its losses are the kernel's
own functions (copper 1.5 Rs |i|^2, :func:`hil.plant.losses.iron_loss`, :func:`hil.plant.losses.inverter_loss`),
so the map is the simulation's, not a second model. Efficiency is output over input: T w / (T w + losses)
motoring, (|T w| - losses) / |T w| braking. The shaft's viscous friction (rotor + coupling) is not in it.
"""

from __future__ import annotations

import math

import numpy as np

from hil.config import PlantConfig
from hil.plant.envelope import current_refs, max_torque
from hil.plant.losses import inverter_loss, iron_loss
from hil.plant.system import drive_record

RPM = 60.0 / (2.0 * math.pi)


def envelope_curves(cfg: PlantConfig, speeds_rpm: np.ndarray, vdc_v: float) -> tuple[np.ndarray, np.ndarray]:
    """(motoring, braking) torque limits [N*m] at the speeds, at ``vdc_v`` and I_max (braking negative)."""
    m, inv = cfg.motor, cfg.inverter
    v = vdc_v / math.sqrt(3.0) * (1.0 - inv.voltage_margin)
    mot, brk = [], []
    for n in speeds_rpm:
        we = m.pole_pairs * n / RPM
        args = (we, v, inv.i_max_a, m.rs_ohm, m.ld_h, m.lq_h, m.flux_wb, float(m.pole_pairs))
        mot.append(max(max_torque(1.0, *args)[0], 0.0))
        brk.append(-max(max_torque(-1.0, *args)[0], 0.0))
    return np.array(mot), np.array(brk)


def operating_losses(cfg: PlantConfig, speed_rpm: float, torque_nm: float, vdc_v: float,
                     drive: np.ndarray | None = None) -> dict[str, float]:
    """Copper, iron and inverter losses [W] at a steady operating point the firmware commands."""
    m, inv = cfg.motor, cfg.inverter
    d = (drive if drive is not None else drive_record(cfg))[0]
    w = speed_rpm / RPM
    v = vdc_v / math.sqrt(3.0) * (1.0 - inv.voltage_margin)
    i_d, i_q = current_refs(torque_nm, m.pole_pairs * w, v, inv.i_max_a, m.rs_ohm, m.ld_h, m.lq_h, m.flux_wb,
                            float(m.pole_pairs))
    return {"copper": 1.5 * m.rs_ohm * (i_d * i_d + i_q * i_q),
            "iron": float(iron_loss(d, i_d, w, m.ld_h, m.flux_wb, float(m.pole_pairs))),
            "inverter": float(inverter_loss(d, i_d, i_q, vdc_v))}


def efficiency_map(cfg: PlantConfig, speeds_rpm: np.ndarray, torques_nm: np.ndarray,
                   vdc_v: float) -> np.ndarray:
    """Efficiency (0..1) on the grid [torque, speed]; NaN outside the envelope and where T w = 0."""
    mot, brk = envelope_curves(cfg, speeds_rpm, vdc_v)
    drive = drive_record(cfg)
    eta = np.full((len(torques_nm), len(speeds_rpm)), np.nan)
    for j, n in enumerate(speeds_rpm):
        for i, t in enumerate(torques_nm):
            p_mech = t * n / RPM
            if not brk[j] <= t <= mot[j] or abs(p_mech) < 1.0:
                continue
            loss = sum(operating_losses(cfg, n, t, vdc_v, drive).values())
            eta[i, j] = p_mech / (p_mech + loss) if p_mech > 0 else (abs(p_mech) - loss) / abs(p_mech)
    return eta

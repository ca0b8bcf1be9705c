"""Named parameter groups of the plant kernel.

Each group is a numpy structured dtype; the kernel takes one record of each (``machine[0]``, ``drive[0]``)
and reads fields by name (``m.rs``), so a new parameter is a new field, not a new positional slot. The
records are mutable: scenario parameter events change the *true* machine (``machine``) while the inverter
firmware keeps its nominal copy (``drive``).
"""

from __future__ import annotations

import numpy as np

F8 = "f8"
N_OCV = 21  # the battery's OCV grid: SOC 0, 0.05, ..., 1

# the true machine and its shaft (what a parameter event changes)
MACHINE = np.dtype([("rs", F8), ("ld", F8), ("lq", F8), ("flux", F8), ("pp", F8), ("j", F8), ("b", F8)])

# the inverter and its firmware: DC link, current limit, current PI on the nominal machine, timing
DRIVE = np.dtype([("vmax", F8), ("imax", F8), ("kpd", F8), ("kid", F8), ("kpq", F8), ("kiq", F8),
                  ("ld0", F8), ("lq0", F8), ("flux0", F8), ("pp0", F8), ("rs0", F8), ("decouple", F8),
                  ("ts_cur", F8), ("h_sub", F8), ("n_cur", F8), ("n_sub", F8), ("v_margin", F8),
                  ("fw", F8),
                  # the DC source: a battery (OCV on a uniform SOC grid, R, capacity, BMS current limits) or,
                  # with battery = 0, a stiff supply at vmax * sqrt(3) (hil.plant.battery)
                  ("battery", F8), ("ocv", F8, (N_OCV,)), ("r_bat", F8), ("q_as", F8), ("soc0", F8),
                  ("i_dis_max", F8), ("i_chg_max", F8),
                  # losses (hil.plant.losses): inverter conduction and switching, machine iron
                  ("inv_v0", F8), ("inv_r", F8), ("inv_esw", F8), ("inv_iref", F8), ("inv_vref", F8),
                  ("f_sw", F8), ("fe_kh", F8), ("fe_ke", F8), ("fe_flux_ref", F8)])


def record(dtype: np.dtype, **values: float) -> np.ndarray:
    """A one-element structured array of ``dtype`` with every field given by name (no silent zeros)."""
    missing = set(dtype.names) - set(values)
    extra = set(values) - set(dtype.names)
    if missing or extra:
        raise ValueError(f"parameter group fields: missing {sorted(missing)}, unknown {sorted(extra)}")
    rec = np.zeros(1, dtype)
    for name, value in values.items():
        rec[name][0] = value
    return rec


def as_dict(rec: np.ndarray) -> dict[str, float]:
    """The record's fields by name (for reports and tests; array fields as lists)."""
    return {name: (rec[name][0].tolist() if rec.dtype[name].shape else float(rec[name][0]))
            for name in rec.dtype.names}

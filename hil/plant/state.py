"""The plant kernel's state vector: one flat float array ``x``, its slots named here.

The first slots are the machine's and the inverter's dynamic state; the ``X_E_*`` slots are energies [J]
integrated in the kernel's electrical substeps (so the ledger closes to the integration error of those
substeps, not to that of 1 ms samples), and the battery's charge drawn. Every slot starts at zero: a state
``np.zeros(NX)`` is a machine at rest on a full-as-configured battery (``soc0`` lives in the drive record)
with nothing integrated yet, so other numba code (the compiled lock-step loop) can build one without help.
"""

from __future__ import annotations

(X_ID, X_IQ, X_W, X_VD, X_VQ, X_INTEG_D, X_INTEG_Q, X_TE, X_TL, X_VLIM,
 X_E_IN,        # electrical energy into the machine's terminals: 1.5 (vd id + vq iq)
 X_E_CU,        # copper loss 1.5 Rs (id^2 + iq^2)
 X_E_SHAFT,     # electromagnetic torque x speed
 X_E_FRICTION,  # the shaft's viscous friction B w^2
 X_E_LOAD,      # energy into the load at the motor shaft (dyno; the car through the gear, inertia included)
 X_T,
 X_VDC,         # DC-link voltage at the last substep [V]
 X_IBAT,        # battery current at the last substep [A] (discharge > 0)
 X_Q_BAT,       # charge drawn from the battery since start [A*s]
 X_E_BAT,       # energy out of the battery's terminals (the DC link), net
 X_E_REGEN,     # energy into the battery's terminals (the part of the flow that charges it)
 X_E_BAT_LOSS,  # the battery's own R I^2 (behind its terminals: in the SOC, not in the ledger)
 X_E_FE,        # iron loss (drawn from the DC link: the core-loss branch of the machine's circuit)
 X_E_INV,       # inverter conduction + switching loss
 X_E_GEAR,      # gear loss (vehicle)
 X_E_WHEEL,     # energy at the wheels, net: road work + the car's kinetic energy (vehicle)
 X_E_AERO, X_E_ROLL, X_E_GRADE,  # the road's share of the wheel energy (vehicle)
 NX) = range(30)

#: the slots sampled into a run's energy series (hil.node.plant_model), by name
ENERGY_SERIES = {"battery": X_E_BAT, "regen": X_E_REGEN, "battery_internal": X_E_BAT_LOSS, "copper": X_E_CU,
                 "iron": X_E_FE, "inverter": X_E_INV, "friction": X_E_FRICTION, "load": X_E_LOAD,
                 "gear": X_E_GEAR, "wheel": X_E_WHEEL, "aero": X_E_AERO, "rolling": X_E_ROLL,
                 "grade": X_E_GRADE, "vdc": X_VDC, "i_bat": X_IBAT, "q_bat": X_Q_BAT}

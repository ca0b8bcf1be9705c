description: >-
  At 3000 rpm under 20 N*m, the true machine changes at t = 1 s (J x2, Rs x1.5, flux -10 %) while the
  controller keeps its nominal values; a 20 -> 40 N*m load step at 1.5 s then meets the drifted machine (paper
  Fig. 4).
duration_s: 2.0
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
load_torque:
  - {t: 0.5, nm: 20}
  - {t: 1.5, nm: 40}
params:
  - {t: 1.0, inertia_kgm2: 0.2, rs_ohm: 0.72, flux_wb: 0.1305}
metrics: {load_step_t: 1.5, observer_t: 1.5}
paper_figure: "Fig. 4"

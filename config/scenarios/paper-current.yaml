description: q-axis current response through the speed step and a 40 N*m load step (paper Fig. 5); iq ripple.
duration_s: 2.0
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
load_torque:
  - {t: 1.0, nm: 40}
metrics: {speed_step_t: 0.0, load_step_t: 1.0}
paper_figure: "Fig. 5"

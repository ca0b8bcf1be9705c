description: Actual vs estimated disturbance torque through a 40 N*m load step at 1 s (paper Fig. 6).
duration_s: 2.0
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
load_torque:
  - {t: 1.0, nm: 40}
metrics: {observer_t: 1.0, load_step_t: 1.0}
paper_figure: "Fig. 6"

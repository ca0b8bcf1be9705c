description: Speed step 0 -> 3000 rpm at no load (paper Fig. 2); rise, overshoot, steady-state error.
duration_s: 1.0
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
metrics: {speed_step_t: 0.0}
paper_figure: "Fig. 2"

# paper-load-step shortened for the golden replay log (tools/make_golden.py): 0.5 s, load step at 0.3 s.
name: paper-load-step-short
description: At 3000 rpm, a 40 N*m load step at t = 0.3 s (paper-load-step shortened to 0.5 s).
duration_s: 0.5
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
load_torque:
  - {t: 0.3, nm: 40}
metrics: {speed_step_t: 0.0, load_step_t: 0.3, observer_t: 0.3}

description: >-
  The car on the road: accelerate to 2700 rpm (42 km/h) with aerodynamic and rolling load, then a 0 -> 8 %
  grade over 1 s at t = 8 s.
duration_s: 14.0
load: vehicle
speed_ref:
  - {t: 0.0, rpm: 2700, ramp_s: 5.0}
grade:
  - {t: 8.0, pct: 8.0, ramp_s: 1.0}
metrics: {load_step_t: 8.0, observer_t: 8.0, steady_window_s: 1.0}

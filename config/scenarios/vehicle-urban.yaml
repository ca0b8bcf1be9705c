description: A short urban cycle with the car attached - accelerate, cruise, a hill, slow down.
duration_s: 20.0
load: vehicle
speed_ref:
  - {t: 0.0, rpm: 1500, ramp_s: 3.0}
  - {t: 6.0, rpm: 3000, ramp_s: 4.0}
  - {t: 15.0, rpm: 1000, ramp_s: 4.0}
grade:
  - {t: 11.0, pct: 5.0, ramp_s: 2.0}
metrics: {steady_window_s: 0.5}

description: >-
  The NEDC drive cycle (config/cycles/, source in the CSV), driven by the VCU robot with the car attached.
duration_s: 1179.0
load: vehicle
cycle: nedc
cycle_preview_s: 0.2
metrics: {steady_window_s: 1.0}

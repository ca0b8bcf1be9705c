description: >-
  The UDDS drive cycle (config/cycles/, source in the CSV), driven by the VCU robot with the car attached.
duration_s: 1369.0
load: vehicle
cycle: udds
cycle_preview_s: 0.2
metrics: {steady_window_s: 1.0}

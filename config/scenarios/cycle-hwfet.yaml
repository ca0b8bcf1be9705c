description: >-
  The HWFET drive cycle (config/cycles/, source in the CSV), driven by the VCU robot with the car attached.
duration_s: 765.0
load: vehicle
cycle: hwfet
cycle_preview_s: 0.2
metrics: {steady_window_s: 1.0}

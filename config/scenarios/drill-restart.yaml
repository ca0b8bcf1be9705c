description: >-
  For fault drills (`hil run drill-restart --kill-ctrl-at 2 --restart-after 0.5`, tools/fault_matrix.py):
  6 s at 1000 rpm with a 20 N*m bench load, long enough for a controller to be killed and restarted.
duration_s: 6.0
load: bench
speed_ref:
  - {t: 0.0, rpm: 1000}
load_torque:
  - {t: 0.5, nm: 20}
metrics: {steady_window_s: 0.5}

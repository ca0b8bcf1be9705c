description: >-
  Fault drill, offline and over the bus (`hil sim drill-feedback-faults`, `hil run --lockstep drill-feedback-faults`):
  every transmit fault kind in turn on the plant's INV_Feedback, 20 ms each, 100 ms apart, at 1000 rpm with a 10 N*m
  bench load. tests/integration/test_drills_offline.py checks that both give the same SAFE/FAULT cycles.
duration_s: 0.8
load: bench
speed_ref:
  - {t: 0.0, rpm: 1000}
load_torque:
  - {t: 0.05, nm: 10}
faults:
  - {t: 0.1, duration_s: 0.02, kind: drop, node: plant, message: INV_Feedback}
  - {t: 0.2, duration_s: 0.02, kind: delay, node: plant, message: INV_Feedback, value: 10}
  - {t: 0.3, duration_s: 0.02, kind: corrupt-crc, node: plant, message: INV_Feedback}
  - {t: 0.4, duration_s: 0.02, kind: corrupt-payload, node: plant, message: INV_Feedback}
  - {t: 0.5, duration_s: 0.02, kind: repeat-counter, node: plant, message: INV_Feedback}
  - {t: 0.6, duration_s: 0.02, kind: skip-counter, node: plant, message: INV_Feedback}
  - {t: 0.7, duration_s: 0.02, kind: silence, node: plant}

# The paper's robustness question as a distribution (issue 13): paper-load-step with the true machine
# drifted from the nominal one the controllers and the current loop were tuned to (inertia +-50 %,
# resistance +-50 %, flux +-10 %), a load step anywhere in 0-60 N*m and speed-sensor noise of 0-3 rpm
# (one standard deviation), for all four controllers in the fair and the paper-style gain sets.
description: >-
  paper-load-step over J +-50 %, Rs +-50 %, flux +-10 % (true machine; controllers keep the nominal
  model), load step 0-60 N*m, speed-sensor noise 0-3 rpm; all controllers, fair and paper-style gains.
scenario: paper-load-step
# the scenario as the sweep runs it: a speed-noise fault over the whole run, its value swept below
scenario_patch:
  faults:
    - {t: 0.0, kind: speed-noise, duration_s: 2.0, value: 0.0}
controllers: [pi, smc-sign, smc-sat, smc-smdo]
gains: [fair, paper]
vary:
  - mechanics.inertia_kgm2=±50%
  - motor.rs_ohm=±50%
  - motor.flux_wb=±10%
  - load_torque[0].nm=0..60
  - faults[0].value=0..3
criteria:
  - recovery_time_s<=0.5
samples: 500
seed: 2026

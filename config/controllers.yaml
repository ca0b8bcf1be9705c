# Named gain sets, selectable per run (--gains NAME). Units: PI kp [A/(rad/s)], ki [A/rad];
# SMC c, k1 [1/s], k3 [A], phi [rad/s]; the SMC-SMDO's observer omega_o [rad/s], phi0 [rad/s].
default: fair
sets:
  fair:
    description: >-
      Equal robustness: every linearised loop (boundary layers as gains k3/phi) keeps a sensitivity peak
      Ms <= 1.6 with 1 ms sampling plus one cycle of delay, broken at the plant input and at the measured
      speed; within that, gains searched for the smallest load-step speed drop (tools/tune_fair.py).
    pi: {kp: 31.79, ki: 1546.0}
    smc-sign: {c: 49.32, k1: 230.9, k3: 2.5, phi: 1.0}
    smc-sat: {c: 49.32, k1: 184.7, k3: 10.62, phi: 2.0}
    smc-smdo: {c: 5.322, k1: 106.3, k3: 61.1, phi: 20.0, omega_o: 543.7, phi0: 0.5}
  paper:
    description: >-
      Paper-style: a soft PI calibrated to the paper's PI figures (185 rpm drop, 0.31 s recovery on
      paper-load-step; tools/tune_fair.py --paper) against strong sliding-mode gains and a fast observer
      (not Ms-bounded).
    pi: {kp: 1.72, ki: 14.1}
    smc-sign: {c: 50.0, k1: 150.0, k3: 5.0, phi: 1.0}
    smc-sat: {c: 50.0, k1: 150.0, k3: 20.0, phi: 5.0}
    smc-smdo: {c: 30.0, k1: 200.0, k3: 10.0, phi: 5.0, omega_o: 250.0, phi0: 2.0}

# The paper's Table 2, as far as its values are known here, and where our rig measures each row.
#
# Known paper values (three): SMC-SMDO rise time 0.21 s on the speed step; PI speed drop 185 rpm and
# PI recovery time 0.31 s on the load step.
#
# Every other paper value is NOT KNOWN HERE and is written `null`. `null` means "unknown to this
# project", not zero and not "not applicable". Do not replace a null with a number that does not come
# from the paper itself (with its table and row cited in the commit).
#
# `scenario` says which of our scenarios (config/scenarios/) measures the row; `metric` is a key of
# hil.analysis.metrics.METRIC_KEYS (definitions there: e.g. recovery = back within ±10 rpm and staying there).
# The paper does not define its metrics; ours may differ from its definitions.
source: >-
  Paper Table 2 (SMC with a sliding-mode disturbance observer vs PI / conventional SMC for an EV PMSM
  drive). Only the three values above are known here.
rows:
  - metric: rise_time_s
    scenario: paper-speed-step
    label: "Rise time 10-90 %, 0 -> 3000 rpm"
    unit: s
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: 0.21}
  - metric: overshoot_pct
    scenario: paper-speed-step
    label: "Overshoot, 0 -> 3000 rpm"
    unit: "%"
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: steady_state_error_rpm
    scenario: paper-speed-step
    label: "Steady-state speed error"
    unit: rpm
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: speed_drop_rpm
    scenario: paper-load-step
    label: "Speed drop, 40 N*m load step at 3000 rpm"
    unit: rpm
    paper: {pi: 185, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: recovery_time_s
    scenario: paper-load-step
    label: "Recovery time after the load step"
    unit: s
    paper: {pi: 0.31, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: iq_ripple_a
    scenario: paper-current
    label: "iq ripple (peak-to-peak, loaded steady state)"
    unit: A
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: estimation_delay_s
    scenario: paper-observer
    label: "Disturbance estimation delay (90 %)"
    unit: s
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: null}
  - metric: estimation_error_nm
    scenario: paper-observer
    label: "Disturbance estimation error (steady)"
    unit: "N*m"
    paper: {pi: null, smc-sign: null, smc-sat: null, smc-smdo: null}

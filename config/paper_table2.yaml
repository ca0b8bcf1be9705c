# The paper's Table 2 ("Performance comparison between PI and the proposed SMC-SMDO control method"): all of
# its 12 values (6 indices x PI and SMC-SMDO), and where our rig measures each row. Source: the paper's text in
# ../shared/paper/ beside this repository (Table 2 in section 4.6; the same numbers in sections 4.1, 4.2, 4.4).
#
# The paper gives only PI and SMC-SMDO; the other controllers' entries are absent (not known). Do not add a
# number that does not come from the paper itself (with its table and row cited in the commit).
#
# `scenario` says which of our scenarios (config/scenarios/) measures the row; `metric` is a key of
# hil.analysis.metrics.METRIC_KEYS (definitions there: e.g. recovery = back within ±10 rpm and staying there;
# steady-state error only once the speed has settled). The paper does not define its metrics; ours may differ
# from its definitions. Its text gives the current ripple as "±3.2 A" (PI) and "±1.1 A" (SMC-SMDO), which is
# neither 4.6 nor 1.7 A peak-to-peak: the table's values are used here as printed.
source: >-
  Paper Table 2 (SMC with a sliding-mode disturbance observer vs PI for an EV PMSM drive), section 4.6.
rows:
  - metric: rise_time_s
    scenario: paper-speed-step
    label: "Rise time 10-90 %, 0 -> 3000 rpm"
    unit: s
    paper: {pi: 0.42, smc-smdo: 0.21}
  - metric: overshoot_pct
    scenario: paper-speed-step
    label: "Overshoot, 0 -> 3000 rpm"
    unit: "%"
    paper: {pi: 6.8, smc-smdo: 0.9}
  - metric: steady_state_error_rpm
    scenario: paper-speed-step
    label: "Steady-state speed error"
    unit: rpm
    paper: {pi: 28, smc-smdo: 6}
  - metric: speed_drop_rpm
    scenario: paper-load-step
    label: "Speed drop, 0 -> 40 N*m load step at 3000 rpm"
    unit: rpm
    paper: {pi: 185, smc-smdo: 52}
  - metric: recovery_time_s
    scenario: paper-load-step
    label: "Recovery time after the load step"
    unit: s
    paper: {pi: 0.31, smc-smdo: 0.12}
  - metric: iq_ripple_a
    scenario: paper-current
    label: "iq ripple (peak-to-peak, loaded steady state)"
    unit: A
    paper: {pi: 4.6, smc-smdo: 1.7}

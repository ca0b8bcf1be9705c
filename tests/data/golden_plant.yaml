# Plant defaults (see README "Physics"). Paper Table 1 gives the motor; the rest is ours and says why.
motor:
  rs_ohm: 0.48          # paper Table 1
  ld_h: 3.5e-3          # paper Table 1 (Ld = Lq: surface PMSM; set them apart for an IPMSM)
  lq_h: 3.5e-3
  flux_wb: 0.145        # paper Table 1 (lambda_f)
  pole_pairs: 4         # paper Table 1
  rated_power_w: 35000  # paper Table 1 (informative)
  rated_speed_rpm: 3000
  rated_torque_nm: 150
mechanics:
  inertia_kgm2: 0.10        # rotor + bench coupling; paper gives none
  friction_nms_per_rad: 0.005
inverter:
  vdc_v: 750                # 800-V class; linear SVPWM limit is Vdc/sqrt(3)
  i_max_a: 250              # peak phase current, shared by every speed controller
  pwm_hz: 10000             # one PWM period of voltage delay
  field_weakening: false    # the golden log predates the torque-mode inverter (id = 0, controllers clamped at +-I_max)
current_loop:
  rate_hz: 10000            # the inverter firmware's dq current PI
  bandwidth_hz: 500
  decoupling: true
simulation:
  substep_hz: 20000         # exact (matrix-exponential) electrical step
  cycle_hz: 1000            # one CAN cycle; the speed loop rate
vehicle:
  mass_kg: 1200
  rolling_coeff: 0.012
  drag_coeff: 0.30
  frontal_area_m2: 2.1
  air_density_kgm3: 1.2
  wheel_radius_m: 0.29
  gear_ratio: 7.0
  gear_efficiency: 0.95
  gravity_ms2: 9.81

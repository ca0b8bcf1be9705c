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
# The traction pack (scenarios with dc_source: battery, e.g. cycle-*): R-int model, hil/plant/battery.py.
battery:
  # cell: Molicel INR-21700-P42A (NMC/NCA 21700, 4.2 Ah nominal, 3.6 V nominal: Molicel's datasheet)
  cells_series: 192            # ours: 192s gives 667-805 V over SOC 0.2-1 (784 V at 0.9), the 800-V class
  cells_parallel: 12           # ours: 50.4 Ah, 36 kWh at 3.6 V nominal: a small car's pack
  cell_capacity_ah: 4.2        # Molicel INR-21700-P42A datasheet (nominal capacity)
  cell_resistance_ohm: 0.020   # ASSUMPTION: a DC resistance (10 s pulse, 25 degC, mid SOC) of the order of
                               # the datasheet's AC impedance for this cell class; not a measured value
  # pseudo-OCV (C/32 discharge-charge, room temperature) of the P42A, as published piecewise-linear in
  # S. Sunil, K. R. Pattipati, B. Balasingam, "Piecewise linear approximation of battery open-circuit voltage
  # characteristics using dynamic programming", IEEE Trans. Instrum. Meas., 2025 (its optimised 10-point
  # lookup table, repository soorajsunil/Piecewise-Battery-OCV, README)
  ocv_soc:    [0.0, 0.0151, 0.0452, 0.0955, 0.1508, 0.2915, 0.4573, 0.8342, 0.9497, 1.0]
  ocv_cell_v: [2.5061, 2.8981, 3.1461, 3.3231, 3.4218, 3.5737, 3.7017, 4.0637, 4.1009, 4.1932]
  soc_start: 0.9               # ours: a charged car leaving home (no regen blocked by a full pack)
  max_discharge_a: 150         # ours (BMS): 12.5 A a cell, 0.3 of the datasheet's 45 A continuous rating
  max_charge_a: 50             # ours (BMS): 4.2 A a cell, the datasheet's standard charge current (1C)
# Losses besides the windings' copper (hil/plant/losses.py). Method of Graovac & Puerschel, Infineon
# application note AN2009-01 "IGBT power losses calculation using the data-sheet parameters" (conduction with
# a threshold and a slope; switching energy scaled linearly with current and DC voltage).
losses:
  # ASSUMPTION: representative of a 1200-V, 400-A automotive IGBT half-bridge module class at 125 degC (switch
  # and diode lumped); not one datasheet. At 100 A and 750 V this gives 448 W (the unit test's hand figure).
  inverter_v0_v: 0.9           # conduction threshold, IGBT ~0.8 V and diode ~1.0 V averaged
  inverter_r_ohm: 2.5e-3       # conduction slope
  inverter_esw_j: 0.040        # E_on + E_off + E_rr at the reference current and voltage below
  inverter_esw_ref_a: 400
  inverter_esw_ref_v: 600
  # ASSUMPTION: iron (Steinmetz-type hysteresis + eddy separation, no-load, scaled with the d-axis flux):
  # 140 W at the rated 3000 rpm (200 Hz), 0.4 % of the paper's 35 kW rated power; 283 W at 5070 rpm (the
  # motor speed at 80 km/h). The paper gives no iron loss.
  iron_kh_w_per_hz: 0.5
  iron_ke_w_per_hz2: 1.0e-3

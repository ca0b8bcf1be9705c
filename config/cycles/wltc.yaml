# WLTC class selection (power-to-mass ratio) and downscaling data, from PyPI wltp 0.1.2a0 (JRC), UN GTR 15
wltc_class1:
  downscale:
    factor_coeffs:
    - 1
    - 0.54
    - -0.54
    p_max_values:
    - 764
    - 61.4
    - 0.22
    phases:
    - 651
    - 848
    - 906
  pmr_limits_w_per_kg:
  - 0.0
  - 22.0
  velocity_limits_kmh:
  - 0.0
  - .inf
wltc_class2:
  downscale:
    factor_coeffs:
    - null
    - - 1
      - 0.6
      - -0.6
    p_max_values:
    - 1574
    - 109.9
    - 0.36
    phases:
    - 1520
    - 1725
    - 1742
    v_max_split: 105
  pmr_limits_w_per_kg:
  - 22.0
  - 34.0
  velocity_limits_kmh:
  - 0.0
  - .inf
wltc_class3a:
  downscale:
    factor_coeffs:
    - - 1.3
      - 0.65
      - -0.65
    - - 1.0
      - 0.65
      - -0.65
    p_max_values:
    - 1566
    - 111.9
    - 0.5
    phases:
    - 1533
    - 1724
    - 1762
    v_max_split: 112
  pmr_limits_w_per_kg:
  - 34.0
  - .inf
  velocity_limits_kmh:
  - 0.0
  - 120.0
wltc_class3b:
  downscale:
    factor_coeffs:
    - - 1.3
      - 0.65
      - -0.65
    - - 1.0
      - 0.65
      - -0.65
    p_max_values:
    - 1566
    - 111.9
    - 0.5
    phases:
    - 1533
    - 1724
    - 1762
    v_max_split: 112
  pmr_limits_w_per_kg:
  - 34.0
  - .inf
  velocity_limits_kmh:
  - 120.0
  - .inf

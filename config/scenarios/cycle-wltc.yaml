description: >-
  WLTC: the class (and downscaling) UN GTR 15 assigns to the configured vehicle by its power-to-mass ratio (config/cycles/, source in the CSV), driven by the VCU robot with the car attached.
duration_s: 1800.0
load: vehicle
dc_source: battery  # the traction pack (plant.yaml battery): Vdc sags under load, braking charges it
cycle: wltc
cycle_preview_s: 0.2
metrics: {steady_window_s: 1.0}

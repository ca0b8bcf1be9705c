description: >-
  The NEDC drive cycle (config/cycles/, source in the CSV), driven by the VCU robot with the car attached.
duration_s: 1179.0
load: vehicle
dc_source: battery  # the traction pack (plant.yaml battery): Vdc sags under load, braking charges it
cycle: nedc
cycle_preview_s: 0.2
metrics: {steady_window_s: 1.0}

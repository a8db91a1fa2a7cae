# The validation run of `rtctl identify --validate` (README, "System identification"): the
# tracking reference (2.5-72.5 mm at 0.2 Hz) with the water flow off, as the identification
# run (identify.yaml) is logged: the model identify fits has no disturbance, and a disturbed
# validation log measures the disturbance, not the model (the tracking scenario, with the
# flow on, validated at ~93 %).
name: validate
description: sine over 2.5-72.5 mm at 0.2 Hz, the water flow off (identify's validation run)
duration_s: 10.0
initial_position_mm: 37.5
reference:
  type: sine
  center_mm: 37.5
  amplitude_mm: 35.0
  frequency_hz: 0.2
  start_s: 0.2
  ramp_s: 1.0
evaluation:
  kind: tracking
  from_s: 0.0

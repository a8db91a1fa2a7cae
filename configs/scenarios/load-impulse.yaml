# The envelope's strike on the nozzle (configs/testbed.yaml `envelope:` load_step_share 0.85,
# load_impulse_ms 5): hold mid-stroke, 6 kN for 5 ms at 1 s (a wave or debris) on top of the
# steady 150 N. Each edge moves the piston by the oil column's compliance, up to ~0.45 mm.
name: load-impulse
description: hold 37.5 mm, 6 kN load impulse of 5 ms at 1 s on top of 150 N
duration_s: 2.0
initial_position_mm: 37.5
reference:
  type: hold
  position_mm: 37.5
disturbance:
  constant_n: 150.0
  step_n: 6000.0
  step_time_s: 1.0
  step_duration_s: 0.005
  seed: 11
evaluation:
  kind: tracking
  from_s: 1.0

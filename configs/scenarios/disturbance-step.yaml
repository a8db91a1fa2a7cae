# Isolates what the disturbance observer contributes: hold mid-travel, then a 400 N step
# of the water-flow force (e.g. the flow generator switched on) at t = 1 s, on top of a
# steady 150 N. The metrics (max |error|, IAE) cover the second after the step.
name: disturbance-step
description: hold 37.5 mm, 400 N force step at 1 s on top of 150 N
duration_s: 2.0
initial_position_mm: 37.5
reference:
  type: hold
  position_mm: 37.5
disturbance:
  constant_n: 150.0
  step_n: 400.0
  step_time_s: 1.0
  seed: 11
evaluation:
  kind: tracking
  from_s: 1.0

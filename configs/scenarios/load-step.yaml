# The envelope's largest sudden change of load (configs/testbed.yaml `envelope:` load_step_share
# 0.85 of the 7.07 kN stall force): hold mid-stroke, the load swung by 6 kN at 1 s, from -2.85 to
# +3.15 kN (both ends inside the sustained load_share of 0.7, as when the jet's side load
# reverses). The oil column's compliance (K_h = 4 beta Ap^2 / Vt = 2.6e7 N/m) lets the piston
# give ~0.45 mm within about a period; the controllers then pull it back against the leakage.
# (A 6 kN step from rest to 6.15 kN sustained lies beyond load_share: tests/test_safety_physics.py.)
name: load-step
description: hold 37.5 mm, the load swung by 6 kN at 1 s (-2.85 -> +3.15 kN)
duration_s: 2.0
initial_position_mm: 37.5
reference:
  type: hold
  position_mm: 37.5
disturbance:
  constant_n: -2850.0
  step_n: 6000.0
  step_time_s: 1.0
  seed: 11
evaluation:
  kind: tracking
  from_s: 1.0

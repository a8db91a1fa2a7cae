# The envelope's sustained load (configs/testbed.yaml `envelope:` load_share 0.7 of the 7.07 kN
# stall force Ap Ps, 4.95 kN) taken at 0.5 s while holding mid-stroke, then held for 12 s: the
# fault-injection study (`rtctl robustness --envelope`) injects its faults at 2 s and judges
# where the nozzle is for 10 s after the fault is detected. The step lies inside load_step_share
# (0.85). On the set's weakest rigs no current holds this load (docs/safety.md, frozen encoder).
name: hold-loaded
description: hold 37.5 mm under the envelope's sustained load, 4.95 kN (0.7 of stall) from 0.5 s
duration_s: 12.5
initial_position_mm: 37.5
reference:
  type: hold
  position_mm: 37.5
disturbance:
  step_n: 4950.0
  step_time_s: 0.5
  seed: 11
evaluation:
  kind: tracking
  from_s: 0.5

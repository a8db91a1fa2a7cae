# The paper's experiment as run on its test bed: an unshaped 37.5 mm step about mid-travel
# (18.75 -> 56.25 mm) under the water-flow disturbance of `step.yaml`. The reference jumps
# within one 1 kHz period (a min-snap segment of 1 ms: at the loop's samples it is the old
# value, then the new one, with zero speed, acceleration and jerk), so the valve saturates
# and the rise is the plant's, not the reference's.
name: step-raw
description: unshaped 37.5 mm step about mid-travel with the 2 m/s water-flow disturbance
duration_s: 3.0
initial_position_mm: 18.75
reference:
  type: minsnap-step
  from_mm: 18.75
  to_mm: 56.25
  start_s: 0.2
  duration_s: 0.001
disturbance:
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: step
  final_window_s: 1.0

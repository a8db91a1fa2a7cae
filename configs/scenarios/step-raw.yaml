# Paper experiments 2/3 as run: an unshaped 37.5 mm step (18.75 -> 56.25 mm) under the
# water-flow disturbance of `step.yaml`. The reference jumps, its derivatives stay 0: the
# valve saturates and the controller's own transient (not a reference's) sets the rise.
name: step-raw
description: unshaped 37.5 mm step about mid-travel with the 2 m/s water-flow disturbance
duration_s: 3.0
initial_position_mm: 18.75
reference:
  type: step
  from_mm: 18.75
  to_mm: 56.25
  start_s: 0.2
disturbance:
  # as step.yaml
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: step
  final_window_s: 1.0

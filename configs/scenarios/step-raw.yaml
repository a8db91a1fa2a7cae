# The paper's experiments 2/3 as run on its test bed: an unshaped 37.5 mm step (18.75 ->
# 56.25 mm, nozzle -12.5 -> +12.5 deg) under the water-flow disturbance. Beside `step` (the
# same move shaped by a min-snap segment) it shows what each controller does with a
# reference the valve cannot follow: a 37.5 mm jump takes at least ~0.24 s at the rated
# 0.158 m/s, so every controller saturates the valve at first.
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
  # as in step.yaml: 150 N mean, 80 N at 0.3 Hz, 40 N RMS turbulence up to 8 Hz
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: step
  final_window_s: 1.0

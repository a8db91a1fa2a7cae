# A chirp over the helmsman's band (configs/testbed.yaml `envelope:` command_frequency_hz): +-10 mm
# about mid-stroke, the frequency swept linearly from 0.1 to 2 Hz over 10 s (peak speed at 2 Hz
# 126 mm/s, 80 % of the valve's rated 158 mm/s), under the water-flow disturbance.
name: chirp
description: chirp 0.1-2 Hz, 27.5-47.5 mm, with the water-flow disturbance
duration_s: 11.0
initial_position_mm: 37.5
reference:
  type: chirp
  center_mm: 37.5
  amplitude_mm: 10.0
  start_hz: 0.1
  end_hz: 2.0
  sweep_s: 10.0
  start_s: 0.2
  ramp_s: 1.0
disturbance:
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: tracking
  from_s: 0.0

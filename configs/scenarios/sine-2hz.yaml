# A helmsman's steering sine at 2 Hz, the envelope's highest (configs/testbed.yaml `envelope:`):
# +-10 mm about mid-stroke, peak speed 2 pi 2 Hz 10 mm = 126 mm/s, 80 % of the valve's rated
# 158 mm/s, under the water-flow disturbance.
name: sine-2hz
description: sine 27.5-47.5 mm at 2 Hz with the water-flow disturbance
duration_s: 4.0
initial_position_mm: 37.5
reference:
  type: sine
  center_mm: 37.5
  amplitude_mm: 10.0
  frequency_hz: 2.0
  start_s: 0.2
  ramp_s: 0.5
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

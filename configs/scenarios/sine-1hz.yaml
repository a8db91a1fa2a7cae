# A helmsman's steering sine at 1 Hz (configs/testbed.yaml `envelope:` command_frequency_hz):
# +-20 mm about mid-stroke, peak speed 2 pi 1 Hz 20 mm = 126 mm/s, 80 % of the valve's rated
# 158 mm/s, under the water-flow disturbance.
name: sine-1hz
description: sine 17.5-57.5 mm at 1 Hz with the water-flow disturbance
duration_s: 5.0
initial_position_mm: 37.5
reference:
  type: sine
  center_mm: 37.5
  amplitude_mm: 20.0
  frequency_hz: 1.0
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

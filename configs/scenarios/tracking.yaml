# Paper experiment 1 (Figs. 7-9): tracking a smooth reference spanning the stroke
# (2.5-72.5 mm of 0-75 mm) under the water-flow disturbance. 0.2 Hz keeps the peak
# speed at 2 pi 0.2 35 mm = 44 mm/s, well inside the valve's rated speed.
name: tracking
description: sine over 2.5-72.5 mm at 0.2 Hz with the 2 m/s water-flow disturbance
duration_s: 10.0
initial_position_mm: 37.5
reference:
  type: sine
  center_mm: 37.5
  amplitude_mm: 35.0
  frequency_hz: 0.2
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

# The helmsman's full-stroke zig-zag (configs/testbed.yaml `envelope:`): the nozzle swung from one
# side to the other, 2.5 <-> 72.5 mm, each 70 mm move a 1 s min-snap segment whose peak speed,
# 35/16 x 70 mm / 1 s = 0.153 m/s, is the valve's rated 0.158 m/s. On a rig with less flow
# gain (the uncertainty set's low edge: 0.6 x flow, 0.9 x supply, 89 mm/s) every controller
# saturates the valve on each move: a valve-limited move, not a runaway.
name: zigzag
description: full-stroke zig-zag 2.5 <-> 72.5 mm at the valve's rated speed, with the water-flow disturbance
duration_s: 7.0
initial_position_mm: 37.5
reference:
  type: setpoints
  times_s: [0.0, 1.0, 2.5, 4.0, 5.5]
  positions_mm: [37.5, 72.5, 2.5, 72.5, 2.5]
  transition_s: 1.0
disturbance:
  # as in tracking.yaml: 150 N mean, 80 N at 0.3 Hz, 40 N RMS turbulence up to 8 Hz
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: tracking
  from_s: 0.0

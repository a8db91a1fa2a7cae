# Paper experiments 2/3 (Figs. 10, 11): a 37.5 mm step under the water-flow disturbance.
# The step is centred on mid-travel (18.75 -> 56.25 mm, nozzle -12.5 -> +12.5 deg) so that
# neither end stop is touched. The reference is shaped by a min-snap segment whose peak
# speed, 35/16 * 37.5 mm / 0.55 s = 0.149 m/s, stays below the valve's rated 0.158 m/s.
name: step
description: 37.5 mm step about mid-travel with the 2 m/s water-flow disturbance
duration_s: 3.0
initial_position_mm: 18.75
reference:
  type: minsnap-step
  from_mm: 18.75
  to_mm: 56.25
  start_s: 0.2
  duration_s: 0.55
disturbance:
  # Water flow of ~2 m/s from a generator 50 cm from the nozzle (Section 4); the force is not
  # given by the paper. Drag on the nozzle ~ 0.5 rho v^2 Cd A with A ~ 0.05 m^2 -> ~100 N,
  # plus jet reaction; we take 150 N mean, a slow 80 N swing at 0.3 Hz (flow meander) and
  # 40 N RMS turbulence up to 8 Hz. Positive force opposes positive piston travel.
  constant_n: 150.0
  sine_amplitude_n: 80.0
  sine_frequency_hz: 0.3
  turbulence_rms_n: 40.0
  turbulence_bandwidth_hz: 8.0
  seed: 11
evaluation:
  kind: step
  final_window_s: 1.0

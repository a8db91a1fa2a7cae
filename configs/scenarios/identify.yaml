# System identification (`rtctl identify`): PID holds mid-stroke while a multi-sine on the
# reference excites the valve. The PID's loop bandwidth is ~0.7 Hz, so above a few Hz the
# piston hardly follows and the current is ~kp x the reference's offset: 1 mm of reference
# gives ~0.53 mA (kp = 2 on normalised signals), i.e. the components act as a current
# dither of ~1.6 mA each. What each band shows:
#   0.05 Hz, 14 mm   sweeps 23.5-51.5 mm: the flow gain and null bias at different
#                    positions (the spring x leakage flow grows with position)
#   0.7-30 Hz        the flow gain (velocity per mA) in both directions
#   62-230 Hz        the spool lag (corner 1/(2 pi tau_v) = 40-160 Hz) and a transport delay
#   230 Hz           as close to the hydraulic mode (~450 Hz, 250 Hz at the softest plant
#                    of the uncertainty set) as the 1 kHz loop can put energy
# Safety (measured on the documented plant): the reference spans 4.8-69.2 mm (the Schroeder
# phases keep the peaks from adding up to 37.5 +- 37 mm), but the piston, which does not
# follow the fast components, stays within 20-55 mm, clear of the soft stroke limits
# (1.5/73.5 mm); the current peaks at 9.6 mA (limit 20 mA), its slew at 3.5 mA/ms (limit
# 20 mA/ms). Run it with the water flow off: the fit cannot see the load force, and a
# steady force through the leakage looks like a null bias.
name: identify
description: multi-sine excitation about mid-stroke under PID, for rtctl identify
duration_s: 24.0
initial_position_mm: 37.5
reference:
  type: multisine
  center_mm: 37.5
  frequencies_hz: [0.05, 0.7, 2.3, 5.9, 13.1, 29.3, 61.7, 113.9, 229.1]
  amplitudes_mm:  [14.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 2.0]
  start_s: 0.5
  ramp_s: 1.0
evaluation:
  kind: tracking
  from_s: 0.0

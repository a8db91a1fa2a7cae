# rtctl configuration for the USV water-jet test bed (Kim & Lee, "Robust sliding
# mode control for a USV water-jet system"). Engineering units carry the unit in
# the key name; everything is converted to SI once, when this file is loaded.
# `rtctl check-config configs/testbed.yaml` validates it.

loop:
  rate_hz: 1000                      # control period 1 ms (the DSP's sample rate is not in the paper)

limits:
  current_limit_ma: 20.0             # command clamp = valve rating
  safe_current_ma: 0.0               # valve current on stop/fault: spool centred, piston holds

# The simulated plant: the truth the HIL simulator integrates (MODEL.md section 1).
plant:
  piston_area_m2: 7.07e-4            # Table 1 ("pressure area of the piston"; 30 mm bore)
  rated_flow_l_min: 6.70             # Table 1 (printed m^3/min, impossible for this valve)
  discharge_coeff: 0.61              # Table 1
  supply_pressure_bar: 100.01        # Table 1
  density_kg_m3: 901.0               # Table 1 (printed 9.01; mineral oil is 850-900)
  total_volume_m3: 5.30e-5           # Table 1 (= Ap x 75 mm stroke)
  mass_kg: 3.37                      # Table 1, nozzle + piston
  stroke_mm: 75.0                    # Section 5: 0-75 mm = nozzle -25..+25 deg
  bulk_modulus_pa: 7.0e8             # assumed: mineral oil with some entrained air
  leakage_m5_per_n_s: 2.0e-12        # assumed Ctl: a worn but serviceable cylinder/valve
  damping_n_s_per_m: 300.0           # assumed b: seals + nozzle pivot in water
  spring_n_per_m: 1000.0             # assumed k: hydrodynamic centring of the nozzle
  rated_current_ma: 20.0             # assumed: a common servo-valve rating (10-40 mA)
  spool_stroke_at_rated_mm: 0.4      # assumed xv at rated current; sets Kv = xv / i_rated
  spool_time_constant_ms: 2.0        # assumed tau_v (~80 Hz valve bandwidth); omitted by the paper
  # The area gradient w is derived so that rated current gives the rated flow at P_L = 0:
  #   w = Q_rated / (Cd * xv_rated * sqrt(Ps / rho))

encoder:
  resolution_mm: 0.01                # assumed (not in the paper)
  noise_std_mm: 0.0                  # white noise on the reading, standard deviation
  delay_samples: 0                   # transport delay in whole loop periods
  seed: 7

# The controllers' nominal model (what the SMC and the observers believe).
# Every key of `plant` may be given here; a key left out takes the plant's value.
# Overriding one section never changes the other.
model: {}

controllers:
  pid:
    # Paper gains, applied to normalised signals: error as a fraction of full
    # stroke, output as a fraction of rated current (MODEL.md 3.1).
    kp: 2.0
    ki: 0.5                          # 1/s
    kd: 0.1                          # s
    derivative_filter_ms: 10.0       # first-order filter on the derivative of the measurement

# Limits on the command and plausibility checks on the feedback (rtctl/safety.py). A failed
# check latches a fault: the valve goes to limits.safe_current_ma at once and stays there
# until `rtctl ctl reset`. Figures are for the 1 kHz loop and the plant above.
safety:
  # --- output limits ---
  current_slew_ma_per_ms: 20.0       # a full reversal (-20 -> +20 mA) takes 2 ms, the spool time
                                     # constant: the valve cannot follow faster, a controller glitch
                                     # is not passed on as one full-scale bang
  soft_stroke_min_mm: 1.5            # no current towards an end stop inside the last 1.5 mm: from the
  soft_stroke_max_mm: 73.5           # rated 0.158 m/s the piston needs ~0.45 mm to stop (spool lag)
                                     # plus 0.16 mm for one period of reaction, so ~2.5x margin; the
                                     # tracking scenario (2.5-72.5 mm) stays outside the zones
  # --- input checks ---
  stale_periods: 3                   # no new frame for more than 3 periods, or 3 repeats of the same
                                     # sequence number: one or two missed frames pass, a dead link not
  jump_margin: 2.0                   # an encoder step above 2 x (rated speed x elapsed time) is a
  jump_extra_counts: 3               # miscount: an assisting load raises the flow to at most sqrt(2)
                                     # x rated; 3 counts cover quantisation and a little noise
                                     # (0.35 mm per 1 ms period with these values)
  position_margin_mm: 0.5            # a reading beyond [-0.5, 75.5] mm is physically impossible
  freeze_current_ma: 6.0             # at 30 % of rated current the piston moves ~47 mm/s, i.e.
  freeze_ms: 30.0                    # ~1.4 mm (140 counts) in 30 ms: not one count in that time
                                     # means the encoder (or the piston) is stuck
  heartbeat_timeout_ms: 350.0        # the DSP sends a heartbeat every 100 ms: three lost in a row
  overrun_trip_periods: 5            # 5 consecutive missed periods (5 ms without control, <= 0.8 mm
                                     # of travel at rated speed) is a burst, not jitter
  device_fault_bits: [watchdog, sensor, overcurrent]   # DSP fault bits that trip the host
                                     # (end_stop is reported, but the soft limits handle it)

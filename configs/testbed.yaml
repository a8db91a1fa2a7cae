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

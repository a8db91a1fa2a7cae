# rtctl configuration for the USV water-jet test bed (Kim & Lee, "Robust sliding
# mode control for a USV water-jet system"). Engineering units carry the unit in
# the key name; everything is converted to SI once, when this file is loaded.
# `rtctl check-config configs/testbed.yaml` validates it.

loop:
  rate_hz: 1000                      # control period 1 ms (the DSP's sample rate is not in the paper)

limits:
  current_limit_ma: 20.0             # command clamp = valve rating
  safe_current_ma: 0.0               # the valve's null current: minus its identified null bias (the
                                     # model's valve_null_bias_ma, 0 here); the safe action acts around it
  safe_action: hold                  # what the DSP does itself when the valve is not following the host
                                     # (disabled, watchdog, after a fault): hold keeps the position it had,
                                     # so the boat keeps its heading (a USV's choice); center steers
                                     # straight ahead, which may be a large move at speed; zero-current
                                     # applies the null current only, for rigs without a position loop on
                                     # the device (a load drifts the piston into an end stop: under 3 kN
                                     # from mid-stroke in 3.2 s). docs/protocol.md "Safe action"
  hold_bandwidth_rad_s: 10.0         # the hold's double pole: k_p = 2 w / K_v = 2.54 mA/mm, k_i = w^2 / K_v
                                     # = 12.7 mA/(mm s), K_v = 7.89 mm/s per mA; far below the hydraulic
                                     # mode (2800 rad/s) and any loop rate 250-2000 Hz
  hold_limit_share: 1.0              # |i - null| up to the rating: the envelope's sustained load (0.7 of
                                     # stall) needs 4.6 mA on the documented rig and more than the rating
                                     # on the set's leakiest (i_hold 33 mA, docs/safety.md); at 0.25 (5 mA)
                                     # the hold let the load push 11 of 23 rigs into an end stop
  center_rate_mm_s: 10.0             # center: the target's slew (mid-stroke from an end in 3.75 s)

# The simulated plant: the truth the HIL simulator integrates (docs/model.md section 1).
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
  # Where a real rig departs from the ideal valve and cylinder (neither is in the paper):
  valve_null_bias_ma: 0.0            # current offset that centres the spool: a nulled valve; data sheets
                                     # allow +-2 % of rated (0.4 mA), and it drifts with temperature and
                                     # supply pressure (the uncertainty set below covers that)
  coulomb_friction_n: 50.0           # assumed: sliding seal friction, 0.7 % of Ap x Ps = 7.1 kN; low-friction
                                     # (PTFE) servo-cylinder seals are 0.5-2 % of the maximum force
  static_friction_n: 70.0            # assumed: breakaway friction, 1.4 x the sliding value
  stribeck_velocity_mm_s: 5.0        # assumed: speed over which breakaway falls to sliding friction
  friction_smoothing_mm_s: 2.0       # model choice: width of the smooth sign of the friction (below ~2 mm/s
                                     # it acts as viscous damping of Fs / 2 mm/s); viscous seal friction is in
                                     # damping_n_s_per_m
  # The area gradient w is derived so that rated current gives the rated flow at P_L = 0:
  #   w = Q_rated / (Cd * xv_rated * sqrt(Ps / rho))

encoder:
  resolution_mm: 0.01                # assumed (not in the paper)
  noise_std_mm: 0.0                  # white noise on the reading, standard deviation
  delay_samples: 0                   # transport delay in whole loop periods
  seed: 7

# How far the real rig may differ from `plant` before it is identified (`rtctl robustness`
# draws plants from this set; the controllers keep `model`). `factor` multiplies the plant's
# value, `range` gives absolute values in the key's unit; each range says why it is that wide.
uncertainty:
  rated_flow_l_min:
    factor: [0.6, 1.4]
    basis: "valve rating, spool stroke at rated current and supply pressure are all assumed; the control law divides by this gain"
  valve_null_bias_ma:
    range: [-0.4, 0.4]
    basis: "+-2 % of the 20 mA rating, the usual data-sheet limit of a servo valve's null bias"
  spool_time_constant_ms:
    factor: [0.5, 2.0]
    basis: "valve bandwidth assumed (~80 Hz); 40-160 Hz covers small servo valves, and it falls with low supply pressure"
  bulk_modulus_pa:
    factor: [0.5, 1.5]
    basis: "effective bulk modulus of oil with entrained air and hoses: 3.5e8 (aerated) to 1.05e9 Pa"
  mass_kg:
    factor: [1.0, 1.6]
    basis: "Table 1 gives the dry mass; the nozzle moves water with it (added mass up to ~60 %)"
  damping_n_s_per_m:
    factor: [0.5, 2.0]
    basis: "viscous seal and pivot damping assumed; seals wear in and water drag varies with flow"
  spring_n_per_m:
    factor: [0.3, 3.0]
    basis: "hydrodynamic centring of the nozzle assumed; it grows with the water speed"
  leakage_m5_per_n_s:
    factor: [0.5, 3.0]
    basis: "assumed; a worn valve or piston seal leaks several times more"
  supply_pressure_bar:
    factor: [0.9, 1.05]
    basis: "pressure-compensated pump and relief valve: -10 % sag under flow, +5 % setting tolerance"
  coulomb_friction_n:
    factor: [0.0, 2.0]
    basis: "seal friction assumed (0.7 % of Ap x Ps); new or dry seals can double it (breakaway scales along)"
  noise_std_mm:
    range: [0.0, 0.02]
    basis: "0-2 counts RMS of electrical noise and vibration on the encoder reading"
  delay_samples:
    range: [0, 1]
    basis: "the DSP's sampling and the link can add one whole period between the encoder and the command"
  disturbance_scale:
    factor: [0.5, 1.5]
    basis: "the water-flow force is estimated from drag, not measured (scenarios/*.yaml)"

# What the rig, the host and the helmsman may do that is no fault (rtctl/config/envelope.py):
# the safety checks derive their thresholds from the model, the uncertainty set above and this
# envelope (docs/safety.md), so nothing inside it may trip them. Shares are of the stall force
# Ap x Ps = 7.07 kN.
envelope:
  load_share: 0.7                    # sustained load: a servo cylinder is sized to hold its largest load
                                     # at P_L <= 2/3 Ps (the pressure of peak hydraulic power), 0.7 with margin
  load_step_share: 0.85              # sudden change of load (a wave or debris striking the nozzle): 6 kN,
                                     # the load step and impulse the issue tried on the rig
  load_impulse_ms: 5.0               # duration of such a strike (configs/scenarios/load-impulse.yaml)
  null_bias_error_ma: 3.0            # how far the valve's null may lie from the model's: data-sheet null
                                     # +-2 %, drift with oil temperature (+-2 % per 40 K, over 80 K), supply
                                     # and back pressure (+-2 % each) add to ~12 % = 2.4 mA (the issue's
                                     # rig showed 2.5 mA); 15 % of rated, a valve out of adjustment beyond it
  host_stall_ms: 2.0                 # a stall of the host or the link the loop rides through whatever the
                                     # current: 2 ms at full speed is ~0.7 mm, inside the 1.5 mm soft zone;
                                     # longer ones are judged by safety.blind_budget_mm (11 ms at rest)
  loop_rate_hz: [250, 2000]          # the rates the bounds are derived and checked over (README: 500-2000)
  command_speed_mm_s: 158.0          # the helmsman's references move at most at the valve's rated speed
                                     # Q/Ap: full-stroke steps at that speed (configs/scenarios/zigzag.yaml)
  command_frequency_hz: 2.0          # sines and chirps up to 2 Hz: the steering bandwidth of a water jet
                                     # (2 Hz at the rated speed is +-12.6 mm; scenarios sine-*, chirp)

# The controllers' nominal model (what the SMC and the observers believe).
# Every key of `plant` may be given here; a key left out takes the plant's value.
# Overriding one section never changes the other.
model: {}

controllers:
  pid:
    # Paper gains, applied to normalised signals: error as a fraction of full
    # stroke, output as a fraction of rated current (docs/model.md 3.1), but for ki, lowered over
    # the uncertainty set (rtctl tune-robust). The command subtracts the model's
    # valve_null_bias_ma (so do the SMCs).
    kp: 2.0                          # paper; checked over the set
    ki: 0.3                          # 1/s; tuned over the set: the paper's 0.5 overshoots the tracking's 2.5 mm turn into the 1.5 mm soft zone (x1.4 disturbance, -0.33 mA bias: min 1.4996 mm; 0.3: 2.19 mm); the step's error at 3 s grows
    kd: 0.1                          # s; paper; checked over the set
    derivative_filter_ms: 10.0       # first-order filter on the derivative of the measurement; checked over the set
  smc-sob:
    # Surface, c3, beta, phi: tuned by `rtctl tune` (one change at a time) on the
    # documented plant at 1 kHz, then checked over the uncertainty set; the observer's schedule
    # (input_gain_error, gain_hold_ms) tuned over the set (`rtctl tune-robust`).
    surface: hydraulic               # c1 = a2, c2 = a3: s ~ a2 x position error, the ~450 Hz hydraulic mode left in place (placing the poles at 100 rad/s instead goes unstable)
    c3_1_s: 100.0                    # position-loop bandwidth, 5x below the spool's 1/tau_v = 500 rad/s; 50..200 all meet the targets, 200 doubles sum|du|
    beta_m_s3: 1.1e4                 # ~ sup|d| (Eq. 16): 31.4 m/s^3 per N of F_d x (150 + 80 + 3 x 40 N)
    switching: sat                   # the lowest sum|du| of sign / sat / implicit (169 vs 350 / 313 mA on the step) at equal accuracy
    boundary_layer_m_s2: 220.0       # phi: beta/phi = 50 1/s; |s| < phi is ~28 um of position error (3 counts)
    bumpless_tau_ms: 20.0            # decay of the start-up offset that makes the first output the current already applied
    observer:
      variant: levant                # homogeneous exponents 2/3, 1/3, 0 (the proven form); the paper's 1/2, 1/2, 0 does as well with matched gains
      lipschitz_m_s3: 1.0e5          # L at rest (the nominal tuning): without a DOB the sign term carries all of d plus the model error in motion; at 3e4 the step error peaks at 0.33 mm
      disturbance_bound_m_s3: 3.0e4  # C_h (Eq. 21-22): |d| ~ 1.1e4 plus spool-lag model error during the step
      input_gain_error: 0.45         # rho, tuned over the uncertainty set: L grows by rho k_u |u| / 1.1 (observers.py); flow x0.6-1.4 times sqrt(supply x0.9-1.05) gives |k_u,true/k_u - 1| <= 0.43; rho = 0.25 runs away on step-raw at flow x1.4, 0.8 holds but chatters more; unscheduled, L = 1e5 ran away at flow x0.8 and x1.2
      gain_hold_ms: 100.0            # tuned over the set's flow-gain corners: the peak current decays over 0.1 s (the spool-lag and DOB residuals outlive a drop of the current); 20 ms also holds there
      substeps: 4                    # 4 internal steps per period: sum|du| 38x lower than with 1; ~6 us per update
      model_valve_lag: true          # the observer's model sees the current through the nominal tau_v (docs/model.md 2 leaves it out): without it smc-sob fails at L = 3e4
  smc-sdob:
    # As smc-sob except for the DOB and what it relieves (tuned by `rtctl tune` on the documented
    # plant, the observer's schedule over the uncertainty set by `rtctl tune-robust`).
    surface: hydraulic               # as smc-sob
    c3_1_s: 100.0                    # as smc-sob, so that the two differ by the DOB only
    beta_m_s3: 3000.0                # ~ sup|d - d^|: the turbulence above kd and the 0.3 Hz swing's lag
    switching: sat                   # lowest sum|du| (74 vs 129 / 118 mA on the step)
    boundary_layer_m_s2: 60.0        # beta/phi = 50 1/s, as smc-sob
    bumpless_tau_ms: 20.0            # as smc-sob (d^ takes the start-up mismatch first, within mu3 - C_h)
    observer:
      variant: levant                # as smc-sob
      lipschitz_m_s3: 3.0e4          # L at rest (the nominal tuning): with d^ in the observer's model the sign term carries only d - d^ and model error; 9e3 still works
      disturbance_bound_m_s3: 1.0e4  # C_h: the residual d - d^ plus model error
      input_gain_error: 0.45         # as smc-sob: the DOB (kd = 30 rad/s) cannot follow the input-gain error when the current jumps; unscheduled, L = 2e5 ran away on step-raw at flow x0.6 and x1.4
      gain_hold_ms: 100.0            # as smc-sob (~3 / kd: d^ has caught up with a drop of the current)
      substeps: 4                    # as smc-sob; ~8 us per update
      model_valve_lag: true          # as smc-sob: margin in L (without it the loop fails at L = 9e3)
    dob:
      bandwidth_rad_s: 30.0          # kd: follows the 0.3 Hz swing with a 4 deg lag; the coupled pair stays stable up to kd ~ 100 and diverges at 300 (tuning.coupled_observer_check)

# Limits on the command and plausibility checks on the feedback (rtctl/runtime/safety.py). A failed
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
  # --- input checks: their thresholds are derived (rtctl/runtime/bounds.py, docs/safety.md)
  # from the model, the uncertainty set and the envelope; these are their physical inputs ---
  blind_budget_mm: 0.5               # drift a blind loop may allow (stale feedback, missed periods): the
                                     # 1.5 mm soft-stroke zone less the ~0.6 mm a full-speed piston needs
                                     # to stop (spool lag + one period) leaves ~0.9 mm; half of it
  noise_sigmas: 5.0                  # encoder noise margin: 5 sigma of the set's worst noise (0.02 mm) on
                                     # the difference of two readings, ~6e-7 per sample of a false trip
  freeze_travel_counts: 3            # a still reading is frozen once the current has guaranteed 3 counts
                                     # of travel (plus the noise margin) beyond the spool lag
  device_watchdog_ms: 100.0          # the DSP's command watchdog (docs/protocol.md): the host never stays
                                     # blind longer than the device would wait before going safe itself
  position_margin_mm: 0.5            # a reading beyond [-0.5, 75.5] mm is physically impossible
  heartbeat_timeout_ms: 350.0        # the DSP sends a heartbeat every 100 ms: three lost in a row
  device_fault_bits: [watchdog, sensor, overcurrent]   # DSP fault bits that trip the host
                                     # (end_stop is reported, but the soft limits handle it)
  # --- runaway supervision (rtctl.runtime.runaway.RunawayMonitor): a trip hands over to
  # daemon.fallback_controller; a runaway of the fallback (or none configured) latches ---
  runaway_error_floor_mm: 5.0        # |r - y| allowed = floor + factor x |r - r_lagged|; floor: the PID holds within 0.5 mm of a 550 N load, < 2 mm left 3 s after a step
  runaway_error_lag_ms: 250.0        # r_lagged: the reference through the PID's position-loop time constant (~0.24 s at the paper's gains)
  runaway_error_lag_factor: 2.0      # the PID on the step and tracking runs needs 0.8 at the plant's valve gain, 1.3 at 0.6x: 1.5x margin there
  runaway_error_ms: 200.0            # for this long without a break: 32 mm at rated speed, under half a full-stroke swing (0.47 s); the PID never exceeds the bound at 0.6-1.4x valve gain
  runaway_innovation_mm: 3.0         # SMC |y - x1^|: <= 0.1 mm nominal, S/D-Ob with 0.02 mm encoder noise up to 1.4 mm (1.06 mm held for 5 ms); a diverging observer passes 30 mm before |r - y| reaches 2 mm
  runaway_innovation_ms: 5.0         # 5 samples in a row: single noisy readings do not trip; in the runaways measured it grows from 3 mm to 15-80 mm in that time

# The controller daemon (`rtctl run`, rtctl/daemon/service.py). It arms at start and holds the
# measured position until `rtctl ctl reference ...`; only armed/running send a current
# other than limits.safe_current_ma. The loopback plant starts at rest with no disturbance.
daemon:
  socket_path: /run/rtctl/rtctl.sock # control socket, mode 0600 (systemd: RuntimeDirectory=rtctl)
  controller: pid                    # at start; `rtctl ctl switch` changes it bumplessly
  fallback_controller: pid           # takes over a controller that raises or returns NaN; none: fault
  loopback_initial_position_mm: 37.5 # loopback driver only: where the simulated piston starts
  setpoint_speed_mm_s: 50.0          # peak speed of the min-snap move to a new set-point (rated: 158)
  spin_us: 200                       # sleep to 200 us before each deadline, then spin: absorbs the
                                     # OS wake-up latency and a wait for the interpreter lock
  gil_switch_interval_us: 100        # a helper thread holding the interpreter lock yields it to the
                                     # loop within ~100 us (default 5 ms would cost 5 periods)
  sched_fifo_priority: 0             # 1-99 runs the loop thread SCHED_FIFO (needs CAP_SYS_NICE); 0: off
                                     # its helper threads run one below it: they share the interpreter
                                     # lock, and one preempted while holding it would stall the loop
  cpu_affinity: []                   # CPUs for the loop thread, e.g. [1] (ideally an isolated one)
  mlockall: false                    # lock the process in RAM (needs CAP_IPC_LOCK or a memlock limit)
  cpu_dma_latency_us: null           # 0 keeps the CPUs out of deep idle states (PM QoS, as cyclictest
                                     # does; costs power); null: leave it to the system
  gc_freeze: true                    # gc.collect(); gc.freeze() and the collector off during the run
  watchdog_max_miss_fraction: 0.1    # no systemd watchdog ping while the loop misses more deadlines
  request_timeout_s: 2.0             # how long a control request waits for the loop to take it
  reset_healthy_ms: 100.0            # `ctl reset` is refused until the feedback passed every check this long (the DSP's watchdog window)

# Telemetry (rtctl/telemetry/writer.py): every cycle goes into a preallocated ring that a
# writer thread empties; a full ring drops records and counts them (status, log).
telemetry:
  log_path: null                     # CSV log of every cycle (`rtctl run --log` overrides); null: none
  ring_records: 16384                # 16 s at 1 kHz of headroom for the writer
  udp:                               # live stream for PlotJuggler ("UDP Server", JSON, port 9870)
    enabled: false
    host: 127.0.0.1
    port: 9870
    rate_hz: 50.0                    # datagrams per second (every 20th cycle at 1 kHz)

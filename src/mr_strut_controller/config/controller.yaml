# Semi-active current controller (controller_node): a ROS parameter file, for any node name
# (`--params-file` this file, or a section /strut/mr_strut_controller of one rig file).  SI units;
# names carry the unit.  `mode` and `lag_compensation` can be changed while the node runs.  The
# node's own parameters status_rows and rt_priority (defaults 10 and 0) may be added here too.
/**:
  ros__parameters:
    mode: passive                 # passive | dp_tracking | force_tracking | constant_force
    model_params: identified      # parameter set for the inverted valve map: initial | identified | FILE
    passive_current_a: 0.5        # passive mode: constant coil current [A]
    safe_current_a: 0.0           # commanded when the observer or the DAQ goes stale [A]
    i_min_a: 0.0                  # current clamp, low [A]
    i_max_a: 2.39                 # current clamp, high [A] (current for the maximum yield stress)
    rate_limit_a_per_s: 2000.0    # current slew limit [A/s]
    stale_timeout_s: 0.05         # observer / DAQ older than this -> safe current [s]
    max_frame_age_s: 0.01         # sample older than this on arrival -> feed-forward only (no PI update) [s]
    wait_for_state: false         # answer a frame only once the observer's state for it is in (deterministic
                                  # lockstep runs; on the rig it adds the observer's latency to the loop)
    lag_compensation: true        # model-based inverse of G(s) = 1/(tau_m s + 1) (Eq 7)
    tau_m_s: 1.8e-3               # yield-stress lag [s] (current-controlled amplifier)
    lag_horizon_s: 1.0e-3         # horizon of the inverse [s]; = control period -> deadbeat
    preview_s: 1.5e-3             # reference look-ahead covering sample -> coil transport delay [s]
    flow_source: observer         # observer (model/state q_m3_s) | velocity (a2i * xdot)
    kp: 0.3                       # PI on the pressure-drop error, in yield-stress units [1]
    ki_per_s: 150.0               # integral gain [1/s]
    q_min_m3_s: 2.0e-6            # below this flow: no feedback, plug holds [m^3/s]
    cavitation_guard: true        # cap the current on extension so chamber 2 stays above p_min_abs_pa
    p_min_abs_pa: 50.0e+3         # chamber 2 not below this absolute pressure on extension [Pa]
    dp_reference:                 # dp_tracking: pressure-drop reference [Pa]
      kind: sine                  # constant | sine | square
      offset_pa: 0.9e+6
      amplitude_pa: 0.3e+6
      frequency_hz: 20.0
      start_s: 0.0
    force_reference:              # force_tracking: force reference [N]
      kind: constant
      offset_n: 1500.0
      amplitude_n: 0.0
      frequency_hz: 0.0
      start_s: 0.0
    absorber_mass_kg: 50.0        # constant_force: effective landing mass [kg]
    absorber_x_end_m: 0.055       # constant_force: stroke by which the energy is absorbed [m]
    absorber_v_min_m_s: 0.01      # constant_force: below this velocity no force is demanded [m/s]

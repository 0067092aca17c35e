# The rig in one parameter file: what `ros2 run mr_strut_hw bringup` and
# `ros2 launch mr_strut_hw rig.launch.py` give every node (--params-file).  One section per node;
# a node takes its own section, and refuses a parameter it does not know (exit 2).  Parameters not
# given here keep their defaults (share/<package>/config/*.yaml).  SI units; names carry the unit.
/strut/mr_strut_hw:
  ros__parameters:
    backend: sim                      # sim (the twin) | nidaq (the real rig: amplifier + DAQ)
    truth_config: truth_default.yaml  # sim: the twin's truth + sensor model
    sample_rate_hz: 10000.0           # DAQ rate [Hz]
    frame_samples: 10                 # samples per daq/frames message
    protocol: hold                    # actuator demand: hold | a campaign test name
    hold_x_m: 0.0                     # position held by 'hold' [m]
    current_source: topic             # coil current from the controller's current/command
    command_topic: current/command    # the only topic commands are taken from
    start_after_subscribers: 3        # first sample once observer, controller, recorder are matched
    i_max_a: 2.39                     # current clamp [A]
    watchdog_timeout_s: 0.1           # commands silent this long -> 0 A [s]
    p_max_gauge_pa: 21.0e+6           # over-pressure fault [Pa gauge]
    x_min_m: -0.002                   # over-travel fault below [m]
    x_max_m: 0.058                    # over-travel fault above [m]
    force_max_n: 25000.0              # actuator force limit [N]
    velocity_max_m_s: 1.0             # actuator velocity limit [m/s]
/strut/mr_strut_observer:
  ros__parameters:
    params: identified                # the model the observer runs: initial | identified | a parameter YAML
    effects: ""                       # comma-separated effects switched on, e.g. minor_loss
    model_frames_samples: 100         # prediction samples per model/frames message
/strut/mr_strut_controller:
  ros__parameters:
    mode: passive                     # passive | dp_tracking | force_tracking | constant_force
    passive_current_a: 0.5            # passive mode: constant coil current [A]
    safe_current_a: 0.0               # observer or DAQ stale -> this current [A]
    i_max_a: 2.39                     # current clamp [A]
    stale_timeout_s: 0.05             # observer / DAQ silent this long -> safe current [s]
/strut/mr_strut_recorder:
  ros__parameters:
    topics: [/strut/daq/frames, /strut/joint_states, /strut/pressure/fluid, /strut/pressure/gas,
             /strut/current/command, /strut/model/frames, /strut/model/state, /strut/controller/status,
             /diagnostics]

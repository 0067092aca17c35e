# Parameters of the hardware node (ros__parameters for any node name: remappable).
# Types are enforced by the node's parameter descriptors: write floats with a decimal point.
/**:
  ros__parameters:
    backend: sim                      # sim (the twin, default) | nidaq (the real rig)
    sample_rate_hz: 10000.0           # DAQ rate [Hz] (paper: DAQ faster than 10 kHz)
    frame_samples: 10                 # samples per daq/frames message (1 kHz of messages)
    state_every_frames: 1             # joint_states / pressure/* every n frames (1 = 1 kHz)
    truth_config: truth_default.yaml  # sim: truth + sensor model (name in share/mr_strut_hw/config, or a path)
    ideal_sensor: false               # sim: bypass the sensor model (no noise, no quantisation)
    realtime: true                    # sim: pace by the wall clock; false = as fast as possible
    lockstep: false                   # sim: wait for each frame's command (deterministic closed-loop tests)
    nidaq_config: nidaq.yaml          # nidaq: channel map and scaling
    protocol: hold                    # actuator demand: hold | a campaign test name (see mr_strut_hw.protocols)
    hold_x_m: 0.0                     # position held by the 'hold' protocol [m]
    current_source: topic             # topic: current/command (watchdog applies) | protocol: the test's schedule
    exit_when_done: false             # leave the process when the protocol has run to its end
    autostart: ""                     # "" (lifecycle services drive it) | inactive | active
    i_max_a: 2.39                     # current clamp [A] (paper Table 1)
    watchdog_timeout_s: 0.1           # command watchdog [s]
    p_max_gauge_pa: 21.0e+6           # over-pressure fault [Pa gauge] (transducer full scale)
    x_min_m: -0.002                   # over-travel fault below [m]
    x_max_m: 0.058                    # over-travel fault above [m]
    force_max_n: 25000.0              # actuator limit [N] (paper section 4)
    velocity_max_m_s: 1.0             # actuator limit [m/s] (paper section 4)
    rt_priority: 0                    # SCHED_FIFO priority 1-99 of the node's threads (0: normal; needs root/CAP_SYS_NICE)

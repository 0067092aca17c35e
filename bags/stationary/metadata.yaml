rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  relative_file_paths:
  - stationary.mcap
  duration:
    nanoseconds: 13280000000
  starting_time:
    nanoseconds_since_epoch: 1767225600000900096
  message_count: 13281
  topics_with_message_count:
  - topic_metadata:
      name: /strut/daq/frames
      type: std_msgs/msg/Float64MultiArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f
    message_count: 13281
  compression_format: ''
  compression_mode: ''
  files:
  - path: stationary.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600000900096
    duration:
      nanoseconds: 13280000000
    message_count: 13281
  custom_data:
    test_name: stationary
    test_kind: stationary
    excitation: holds every 6 mm, 1.2 s each
    currents_a: '[0.0]'
    test_meta: '{"current_a": 0.0, "excitation": "holds every 6 mm, 1.2 s each", "hold_s": 1.2, "points_m": [0.0, 0.006, 0.012, 0.018000000000000002, 0.024, 0.03, 0.036, 0.042, 0.048], "step_m": 0.006, "test_kind": "stationary"}'
    truth: '{"config": {"sensor": {"channels": {"current_a": {"bits": 16, "noise_std": 0.002, "range": [-3.0, 3.0]}, "displacement_m": {"bits": 16, "noise_std": 5e-06, "range": [-0.005, 0.065]}, "force_n": {"bits": 16, "noise_std": 10.0, "range": [-25000.0, 25000.0]}, "p_fluid_pa": {"bits": 16, "noise_std": 2000.0, "range": [0.0, 21000000.0]}, "p_gas_pa": {"bits": 16, "noise_std": 1000.0, "range": [0.0, 21000000.0]}}, "seed": 2007}, "truth": {"effects": ["minor_loss", "fluid_inertia", "gas_heat_transfer", "seal_friction"], "form": "mass", "max_step_s": 2.5e-05, "method": "ab2", "parameters": {"c_visc_n_s_m": {"provenance": "assumed", "value": 200.0}, "f_coulomb_n": {"provenance": "assumed", "value": 100.0}, "inertance_kg_m4": {"provenance": "derived", "value": 1030000.0}, "k_minor": {"provenance": "paper", "value": 2.5}, "tau_th_s": {"provenance": "assumed", "value": 0.7}}, "params": "identified"}}, "effects": ["minor_loss", "fluid_inertia", "gas_heat_transfer", "seal_friction"], "form": "mass", "max_step_s": 2.5e-05, "method": "ab2", "source": "/work/main/src/mr_strut_hw/config/truth_reference.yaml", "values": {"a1o_m2": 0.0008, "a2i_m2": 0.0011, "b_m": 0.06415, "beta_pa": 300000000.0, "c_visc_n_s_m": 200.0, "f_coulomb_n": 100.0, "h_m": 0.0006, "i_max_a": 2.39, "i_sat_a": 1.55, "inertance_kg_m4": 1030000.0, "k_minor": 2.5, "l_m": 0.014, "la_m": 0.00578, "li_m": 0.00822, "m_poly": 1.33, "mu_pa_s": 0.14, "p_atm_pa": 101325.0, "pa0_gauge_pa": 750000.0, "rho0_kg_m3": 2370.0, "stroke_m": 0.06, "tau_m_s": 0.0018, "tau_th_s": 0.7, "tau_y_1a_pa": 43000.0, "v10_m3": 4e-05, "v20_m3": 0.00012, "v_eps_m_s": 0.001, "va0_m3": 6.6e-05}}'
    rig: '{"a1o_m2": 0.0008, "a2i_m2": 0.0011, "b_m": 0.06415, "h_m": 0.0006, "i_max_a": 2.39, "l_m": 0.014, "la_m": 0.00578, "li_m": 0.00822, "p_atm_pa": 101325.0, "pa0_gauge_pa": 750000.0, "rho0_kg_m3": 2370.0, "stroke_m": 0.06, "v10_m3": 4e-05, "v20_m3": 0.00012}'
    generator: mr_strut_hw.campaign (fast path, no DDS)
    sample_rate_hz: '10000'
    frame_samples: '10'
    duration_s: '13.280100'
    safety: '{"faults": [], "commands_clamped": 0}'
  ros_distro: rosbags

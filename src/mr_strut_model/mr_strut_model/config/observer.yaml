# Live observer (observer_node): the model that runs in step with the rig, and its EKF.
# params/effects/overrides: the same model the workbench validates offline; switch an effect
# found offline on here (e.g. effects: [minor_loss]) and its fitted values under overrides.
params: identified            # initial | identified | FILE (a parameter YAML, e.g. from mr-strut validate)
effects: []                   # effect plug-ins switched on (docs/effects.md names)
overrides: {}                 # NAME: VALUE, SI, e.g. {k_minor: 2.5}
current_source: measured      # measured (DAQ current_a) | command (the current/command topic)
sigma_p_fluid_pa: 5.0e+3      # EKF measurement noise std, fluid pressure
sigma_p_gas_pa: 5.0e+3        # EKF measurement noise std, gas pressure
q_p2_pa2_per_s: 4.0e+12       # EKF process noise spectral density, P2
q_p1_pa2_per_s: 4.0e+10       # EKF process noise spectral density, P1
q_tau_pa2_per_s: 4.0e+10      # EKF process noise spectral density, tau_y
fit_window_s: 10.0            # live fit % in /diagnostics over this window

# Sim twin truth: what the "real" strut does.  The model side never reads this file.
# Values: provenance tags as docs/model.md section 2 (paper / derived / assumed).
truth:
  params: identified          # base set of mr_strut_model (the paper's Part 2 identified values)
  effects: []                 # physical effects switched on in the truth (docs/effects.md); the vapour-
                              # pressure floor (cavitation's physics) is always on, p_vap_pa sets it (default 2 kPa)
  parameters: {}              # overrides / effect parameters, e.g. {k_minor: {value: 2.5, provenance: paper}}
  form: mass                  # mass-conserving continuity
  max_step_s: 2.5e-5          # RK4 step: the model default (stable at 1.7 GPa, and for fluid inertia at the plug)
  method: rk4                 # integrator: rk4, or ab2 (one evaluation per step, ~3x faster, ~1e-4 NRMSE from rk4)
sensor:
  seed: 1
  channels:                   # noise_std in the channel's unit; 16-bit ADC over the transducer range
    p_fluid_pa:     {noise_std: 2000.0, range: [0.0, 21.0e+6], bits: 16}   # paper: 0-21 MPa gauge; noise assumed
    p_gas_pa:       {noise_std: 1000.0, range: [0.0, 21.0e+6], bits: 16}   # paper: 0-21 MPa gauge; noise assumed
    displacement_m: {noise_std: 5.0e-6, range: [-0.005, 0.065], bits: 16}  # assumed LVDT
    force_n:        {noise_std: 10.0, range: [-25000.0, 25000.0], bits: 16}  # load cell, actuator range (paper)
    current_a:      {noise_std: 0.002, range: [-3.0, 3.0], bits: 16}       # assumed amplifier current monitor

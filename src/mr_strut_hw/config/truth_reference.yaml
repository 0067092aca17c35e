# Reference truth of bags/: the sim twin reproducing what the paper saw (docs/effects.md):
# minor losses around K = 2.5, fluid inertia, gas heat transfer and seal friction, on top of the
# paper's identified parameters.  The model side never reads this file.
truth:
  params: identified
  effects: [minor_loss, fluid_inertia, gas_heat_transfer, seal_friction]
  parameters:
    k_minor:         {value: 2.5,    provenance: paper}    # "K ~ 1-3 (entry, exit, spiders)"; the paper's minor losses
    inertance_kg_m4: {value: 1.03e+6, provenance: derived}  # I_h ~ 1.2 rho l / (b h)
    tau_th_s:        {value: 0.7,    provenance: assumed}  # gas thermal time constant
    f_coulomb_n:     {value: 100.0,  provenance: assumed}  # seal Coulomb friction
    c_visc_n_s_m:    {value: 200.0,  provenance: assumed}  # seal viscous friction
  form: mass
  max_step_s: 2.5e-5          # the model default; 100 us mis-integrates the valve flow next to the plug when
                              # fluid inertia is on (steady dP 16 % below the yield pressure)
  method: ab2                 # one evaluation per step (RK4 takes four): the campaign at > 50x real time;
                              # agrees with rk4 to < 1e-4 NRMSE with these effects (tests/test_integrators.py)
sensor:
  seed: 2007
  channels:
    p_fluid_pa:     {noise_std: 2000.0, range: [0.0, 21.0e+6], bits: 16}
    p_gas_pa:       {noise_std: 1000.0, range: [0.0, 21.0e+6], bits: 16}
    displacement_m: {noise_std: 5.0e-6, range: [-0.005, 0.065], bits: 16}
    force_n:        {noise_std: 10.0, range: [-25000.0, 25000.0], bits: 16}
    current_a:      {noise_std: 0.002, range: [-3.0, 3.0], bits: 16}

# The paper's Part 1 ("initial") model parameters, before identification.
parameters:
  mu_pa_s:      {value: 0.1,     provenance: assumed}   # docs/model.md section 2: 0.1 Pa s assumed
  tau_y_1a_pa:  {value: 16.0e+3,  provenance: paper}     # initial FEA estimate at 1 A
  i_sat_a:      {value: 1.55,    provenance: assumed}   # tanh shape of tau_ss(I)
  beta_pa:      {value: 1.7e+9,   provenance: assumed}
  va0_m3:       {value: 60.0e-6, provenance: assumed}
  m_poly:       {value: 1.1,     provenance: assumed}
  tau_m_s:      {value: 1.8e-3,  provenance: paper}     # Eq 7 (current-controlled amplifier)
effects: []

# The paper's Part 2 identified parameters (Batterbee et al. 2007, section 5).
parameters:
  mu_pa_s:      {value: 0.14,    provenance: paper}
  tau_y_1a_pa:  {value: 43.0e+3,  provenance: paper}
  i_sat_a:      {value: 1.55,    provenance: assumed}   # 75.65 kPa tanh(I/1.55 A) through 43 kPa at 1 A
  beta_pa:      {value: 0.3e+9,   provenance: paper}
  va0_m3:       {value: 66.0e-6, provenance: paper}
  m_poly:       {value: 1.33,    provenance: paper}
  tau_m_s:      {value: 1.8e-3,  provenance: paper}     # Eq 7
effects: []

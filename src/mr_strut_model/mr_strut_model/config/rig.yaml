# Reference rig: lab-scale RALLYE strut with one MR valve stage (docs/model.md section 2).
# Provenance: paper = Batterbee et al. (2007) Part 2 / Table 1; derived = arithmetic on paper
# values (shown); assumed = the paper is silent.  SI units throughout.
parameters:
  l_m:          {value: 14.0e-3,  provenance: paper}     # Table 1 valve length
  la_m:         {value: 5.78e-3,  provenance: paper}     # active length 2 t_b, t_b = 2.89 mm
  li_m:         {value: 8.22e-3,  provenance: paper}     # inactive length l - la
  h_m:          {value: 0.6e-3,   provenance: paper}     # gap
  b_m:          {value: 64.15e-3, provenance: derived}   # pi * d, d = 20.42 mm (not 2 pi d)
  a2i_m2:       {value: 1.10e-3,  provenance: derived}   # from dP_off = 3.02/2.26 MPa at 1 m/s
  a1o_m2:       {value: 8.0e-4,   provenance: assumed}
  v10_m3:       {value: 40.0e-6,  provenance: assumed}
  v20_m3:       {value: 120.0e-6, provenance: assumed}
  stroke_m:     {value: 60.0e-3,  provenance: assumed}
  rho0_kg_m3:   {value: 2370.0,   provenance: derived}   # Re = 2 rho Q/(b mu) = 815
  pa0_gauge_pa: {value: 0.75e+6,   provenance: paper}
  p_atm_pa:     {value: 101325.0, provenance: assumed}
  i_max_a:      {value: 2.39,     provenance: paper}     # Table 1

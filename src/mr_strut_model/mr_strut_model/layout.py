"""Index layout of the flat parameter vector the compiled kernel reads.

The base model parameters sit at the fixed indices below; each enabled effect's
parameters follow, in the order the effect declares them (see ``effects/base.py``).
Pressures in the vector are absolute where noted.
"""

P_MU = 0          # plastic viscosity [Pa s]
P_TAU_SAT = 1     # tau_ss(I) = tau_sat tanh(I / i_sat) [Pa]
P_I_SAT = 2       # [A]
P_BETA = 3        # bulk modulus [Pa]
P_VA0 = 4         # gas volume at x = 0 [m^3]
P_M = 5           # polytropic exponent [1]
P_TAU_M = 6       # yield-stress lag [s]
P_LA = 7          # active valve length [m]
P_LI = 8          # inactive valve length [m]
P_H = 9           # gap [m]
P_B = 10          # gap width [m]
P_A2I = 11        # piston area [m^2]
P_A1O = 12        # rod area [m^2]
P_V10 = 13        # chamber-1 fluid volume at x = 0 [m^3]
P_V20 = 14        # chamber-2 fluid volume at x = 0 [m^3]
P_RHO0 = 15       # fluid density at atmospheric pressure [kg/m^3]
P_PA0 = 16        # gas charge at x = 0, ABSOLUTE [Pa]
P_PATM = 17       # atmospheric pressure [Pa]
N_BASE = 18

# Fixed state indices (mass-conserving form): fluid mass in chamber 1 and 2, yield stress.
S_M1 = 0          # [kg]
S_M2 = 1          # [kg]
S_TAU = 2         # [Pa]
# Constant-density form (the paper's Eqs 3-5): gas volume and chamber-2 pressure.
S_VA = 0          # [m^3]
S_P2 = 1          # absolute [Pa]
N_STATE_BASE = 3

# Columns of the kernel's per-sample output.
O_P2 = 0          # chamber 2 (fluid side) absolute pressure [Pa]
O_P1 = 1          # chamber 1 (gas side) absolute pressure [Pa]
O_FORCE = 2       # strut force [N]
O_TAU = 3         # yield stress [Pa]
O_Q = 4           # valve volume flow 2 -> 1 [m^3/s]
O_VA = 5          # gas volume [m^3]
O_MASS = 6        # total fluid mass [kg]
N_OUT = 7

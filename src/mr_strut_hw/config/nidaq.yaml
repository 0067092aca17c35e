# NI-DAQmx channel map of the rig (assumed wiring; edit to the rig's).  SI = offset + slope * volts.
device: Dev1
sample_rate_hz: 10000.0
terminal: DIFF
ai:
  displacement_m: {physical: Dev1/ai0, slope: 0.007, offset: 0.030, volts: [-10.0, 10.0]}   # LVDT +-70 mm / 10 V about 30 mm
  p_fluid_pa:     {physical: Dev1/ai1, slope: 2.1e+6, offset: 0.0, volts: [0.0, 10.0]}       # 0-21 MPa gauge / 0-10 V
  p_gas_pa:       {physical: Dev1/ai2, slope: 2.1e+6, offset: 0.0, volts: [0.0, 10.0]}       # 0-21 MPa gauge / 0-10 V
  force_n:        {physical: Dev1/ai3, slope: 2500.0, offset: 0.0, volts: [-10.0, 10.0]}     # load cell +-25 kN / 10 V
  current_a:      {physical: Dev1/ai4, slope: 0.3, offset: 0.0, volts: [-10.0, 10.0]}        # Kepco BOP current monitor
ao:
  current_cmd_a:  {physical: Dev1/ao0, slope: 0.3, offset: 0.0, volts: [0.0, 8.0]}          # BOP 0.3 A/V; 0-2.4 A
  x_demand_m:     {physical: Dev1/ao1, slope: 0.005, offset: 0.030, volts: [-10.0, 10.0]}   # actuator +-50 mm / 10 V about 30 mm

# The paper's scenario 1 (configs/sim_mva.yaml) with its optional impedance ramp (Sec. 4): while the
# slave is within 3 mm of the heart surface and not yet in contact, the master's and the slave's
# impedances rise continuously toward the master's contact impedance Z_m2 over 0.1 s (and fall
# back when it moves away), anchored where the rise began, so that the operator feels the force
# build before contact instead of at the switch. The telemetry's impedance_blend shows it: 0 in
# free space, 0 -> 1 as the slave nears the heart, no jump in the references at its start.
#   teleop run configs/sim_mva_ramp.yaml
extends: sim_mva.yaml
name: sim_mva_ramp
controller:
  ramp:
    distance_m: 0.003
    time_s: 0.1

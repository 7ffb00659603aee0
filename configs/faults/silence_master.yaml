# Fault injection: the master robot's node goes silent (power or cable lost: it neither sends nor hears),
# at 12 s, in firm contact (which runs from about 10 s to 29 s), in the paper's scenario 1 over the
# virtual CAN bus. The supervisor must catch it, back the slave away from the beating heart and hold.
#   teleop run configs/faults/silence_master.yaml     # exits 3, naming the fault
extends: ../vcan_mva.yaml
name: fault_silence_master
paper_scenario: null
duration_s: 14.0
faults:
  - {kind: silence, device: master_robot, at_s: 12.0}

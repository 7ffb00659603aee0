# Fault injection: the slave robot's own node goes silent (power or cable lost: it neither sends nor
# hears anything), the worst case, at 12 s, in firm contact (which runs from about 10 s to 29 s), in
# the paper's scenario 1 over the virtual CAN bus. Nothing can command the slave any more: its
# drive's command watchdog (10 ms, the simulated robot's `command_timeout_s`) quick-stops it at
# 20 m/s^2 (`quick_stop_deceleration_m_s2`) and brakes it where it stops. The supervisor sees the
# slave's state go stale and latches; the heart beats on against the stopped tool, the tissue force
# stays below the 5.5 N limit.
#   teleop run configs/faults/silence.yaml     # exits 3, naming the fault
extends: ../vcan_mva.yaml
name: fault_silence
paper_scenario: null
duration_s: 14.0
faults:
  - {kind: silence, device: slave_robot, at_s: 12.0}

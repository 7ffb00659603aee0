# configs/vcan_mva.yaml (scenario 1 at 1 kHz, every device behind a CAN bus) with the simulated side
# in a process of its own: the rig, on its own clock, as hardware would be.
#   teleop rig configs/rig_mva.yaml      # the world and the firmware nodes; serves can0 on loopback
#   teleop run configs/rig_mva.yaml      # the host, in another shell: drives the rig as it would hardware
# Only the buses: block differs from the in-process bus (and the clock, and the gains, see below).
extends: vcan_mva.yaml
name: rig_mva
clock: wall                 # the rig runs on the wall clock: so must the host
# Scenario 1 up to 2.5 s into its first firm contact (from 10.03 s). The delay-tolerant gains below
# hold contact less firmly than vcan_mva's: at the second contact (13-14 s) the tissue force steps
# by 1.1-1.2 N in a cycle, past the supervisor's 1 N sensor-jump check, on the lockstep clock too.
duration_s: 12.5

buses:
  can0:
    interface: remote       # python-can-remote: CAN frames over a WebSocket between the two processes
    channel: ws://127.0.0.1:54701/   # loopback; a network address is refused without mutual TLS (tls:)
    receive_timeout_s: 0.0005        # wait up to half a period for this cycle's answers; later ones count next cycle

controller:
  # Across processes an answer may come a period or two after its SYNC, and on a time-sharing
  # kernel a cycle of the host's now and then starts a few periods late, so the robots have moved
  # several steps since the last sample. vcan_mva's gains (Kp 0.37, Ki 9, Kd 0.0046) are stable
  # only with no delay. These are stable with up to four periods of it (teleop.stability), and Kd
  # acts on the robot's measured velocity (derivative: velocity, as the da Vinci Research Kit's PID
  # does), not on the error's change over a period, which a late sample turns into a jolt.
  master:
    pid: {kp: 0.17, ki: 3.0, kd: 0.0015, output_limit: 1.0e-3, derivative: velocity}
  slave:
    pid: {kp: 0.17, ki: 3.0, kd: 0.0015, output_limit: 1.0e-3, derivative: velocity}

safety:
  # Two processes on a time-sharing kernel (README, "The simulated side in a process of its own"):
  # - now and then both stall for a few ms at once, so a reading is 5-6 ms old when the host next
  #   reads it: the watchdog allows 10 ms here (the default, 5 ms, is for a real-time host);
  # - a stall's SYNCs are answered after their cycle's wait, each a lost frame, and the default limit
  #   (none in 100 ms) would latch at the first. The frames are late, not lost, and the watchdog
  #   still bounds how old the data may be.
  staleness_limit_s: 0.010
  lost_frames_limit: 80

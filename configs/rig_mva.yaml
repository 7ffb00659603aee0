# configs/vcan_mva.yaml (scenario 1 at 1 kHz, every device behind a CAN bus) with the simulated side
# in a process of its own: the rig, on its own clock, as hardware would be.
#   teleop rig configs/rig_mva.yaml      # the world and the firmware nodes; serves can0 on loopback
#   teleop run configs/rig_mva.yaml      # the host, in another shell: drives the rig as it would hardware
# Only the buses: block differs from the in-process bus (and the clock, and the gains, see below).
extends: vcan_mva.yaml
name: rig_mva
clock: wall                 # the rig runs on the wall clock: so must the host

buses:
  can0:
    interface: remote       # python-can-remote: CAN frames over a WebSocket between the two processes
    channel: ws://127.0.0.1:54701/   # loopback; a network address is refused without mutual TLS (tls:)
    receive_timeout_s: 0.0005        # wait up to half a period for this cycle's answers; later ones count next cycle

controller:
  # Across processes an answer may come a period or two after its SYNC: vcan_mva's gains (Kp 0.37,
  # Ki 9, Kd 0.0046) are stable only with none. These keep both PHANToM loops stable with up to two
  # periods of delay (`teleop tune` margins), at the price of looser tracking.
  master:
    pid: {kp: 0.17, ki: 3.0, kd: 0.0015, output_limit: 1.0e-3}
  slave:
    pid: {kp: 0.17, ki: 3.0, kd: 0.0015, output_limit: 1.0e-3}

safety:
  # Across processes on a time-sharing kernel a share of the answers come after the cycle's wait
  # (README, "The simulated side in a process of its own"): each counts as a lost frame, and the
  # default limit (none in 100 ms) would latch in the first second. The frames are late, not lost;
  # the staleness watchdog (5 ms, the default) still bounds how old the data may be.
  lost_frames_limit: 80

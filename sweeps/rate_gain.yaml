# Control rate x the slave's proportional gain on the PHANToM model (sim.phantom): the simulated
# stable region against the analytic check of teleop.stability (the discrete closed-loop pole
# radius of the PID on the ZOH-sampled nominal plant, drawn as the red contour at radius 1).
# Points the check refuses (radius >= 1) are recorded as refused and not simulated: the map shows
# where the simulation of the accepted ones is stable, tracks, and stays out of the safety latch.
#   teleop sweep sweeps/rate_gain.yaml --out runs/rate_gain
#
# The master keeps the 1 kHz gains of configs/vcan_mva.yaml (stable at every rate here); the slave
# has their ki and kd, and the kp of the grid. Shortened as sweeps/heart_tissue.yaml (a press four
# times faster, 6.2 s, ending in firm contact): the slave's loop is exercised in free space, at the
# contact switch and in contact.
#
# What it showed (docs/sweeps/rate_gain/): the check and the simulation agree that every point the
# check accepts at kp >= 30 (5 and 10 kHz) is stable and tracks to about 1e-6 m. They differ below:
# every accepted point with kp <= 3 (radius 0.96 to 0.9997, at every rate) latches the supervisor's
# slave reference-velocity limit (0.5 m/s) within 0.3 s of the contact switch (about 3.2 s in). The
# check is of the free-space PID loop on the nominal plant; at the switch the slave's reference
# model becomes Z_s2 (4 g, 50 rad/s) driven by the measured tissue force, and a slave that tracks
# loosely lets that reference run away: stable in the linear sense, unsafe. Around radius 1 the
# check itself is marginal (0.9999 to 1.0001 for kp 10 to 100 at 5 and 10 kHz: the slow integral
# pole sits at z ~ 1), which is why its boundary (red) wanders there.
base: ../configs/sim_mva.yaml
set:
  duration_s: 6.2
  world.operator.force.frequency_rad_s: 0.6283185307179586
  controller.master.pid: {kp: 0.37, ki: 9.0, kd: 0.0046, output_limit: 1.0e-3}
  controller.slave.pid.ki: 9.0
  controller.slave.pid.kd: 0.0046
grid:
  controller.rate_hz: [1000, 2000, 5000, 10000]
  controller.slave.pid.kp: [0.3, 1.0, 3.0, 10.0, 30.0, 100.0]
seeds: 1
maps: [slave_tracking_mae_m, hfcs_ratio, force_mae_n]

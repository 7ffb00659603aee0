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

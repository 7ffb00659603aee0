# Force scale, heart amplitude and sensor noise, 200 random points x 5 seeds: where do the paper's
# acceptance bands hold (HFCS ratio 0.85-1.10, force MAE <= 0.20 N; sweep.md tabulates the share of
# runs in the bands by each parameter)? Scenario 1 (configs/sim_mva.yaml).
#   teleop sweep sweeps/robustness.yaml --out runs/robustness
#
# Shortened as sweeps/heart_tissue.yaml (the press four times faster, 6.2 s, ending in firm
# contact): the paper's third band, firm contact >= 15 s of its 40 s trial, becomes >= 2 s of this
# one (its firm contact starts about 3.2 s in). Even so it is 1000 runs: about an hour on two
# cores; on a cluster, `--scheduler`.
base: ../configs/sim_mva.yaml
set:
  duration_s: 6.2
  world.operator.force.frequency_rad_s: 0.6283185307179586
random:
  n: 200
  seed: 13
  ranges:
    controller.force_scale: {low: 0.3, high: 1.0}
    world.heart.amplitude_m: {low: 0.002, high: 0.008}
    world.noise.variance_n2: {low: 1.0e-4, high: 5.0e-2, log: true}
seeds: 5
maps: [hfcs_ratio, force_mae_n]
bands:
  hfcs_ratio: [0.85, 1.10]
  force_mae_n: [null, 0.20]
  firm_contact_s: [2.0, null]

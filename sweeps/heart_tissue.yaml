# Heart rate x tissue stiffness on the paper's scenario 1 (configs/sim_mva.yaml: the paper's PID
# gains at 10 kHz, Table 3's impedances): where does the scheme keep its HFCS ratio, and how close
# is the linear prediction |Z_e / (Z_s2 + Z_e)| (drawn beside it on map_hfcs_ratio.png)?
#   teleop sweep sweeps/heart_tissue.yaml --out runs/heart_tissue
#
# Shortened, to run in minutes on two cores: the operator's press f_h* = 5 - 5 cos(w t) is four
# times faster (w = 0.2 pi rad/s instead of 0.05 pi: it peaks at 5 s, not 20 s) and the run ends
# at 6.2 s, in firm contact, before she lets go: about 3 s of firm contact instead of 19 s, every
# heartbeat rate still seen for 3 to 8 beats. The full scenario: drop the set: entries below.
base: ../configs/sim_mva.yaml
set:
  duration_s: 6.2
  world.operator.force.frequency_rad_s: 0.6283185307179586
grid:
  # 60, 80, 100, 120 and 150 bpm (the paper's heart: 7.5 rad/s, about 72 bpm)
  world.heart.frequency_rad_s: [6.283185307179586, 8.377580409572781, 10.471975511965976, 12.566370614359172, 15.707963267948966]
  # k_e around Table 3's 200 N/m
  world.tissue.stiffness_n_per_m: [100, 200, 400, 800]
seeds: 1
maps: [hfcs_ratio, force_mae_n]
bands:
  hfcs_ratio: [0.85, 1.10]
  force_mae_n: [null, 0.20]

# The paper's experiments (Sec. 5.1, Table 5), scenario 2 (soft tissue cutting, k_f 1): scenario 1's
# setup (configs/exp_mva.yaml), with the operator's force passed to the tissue unscaled.
#   teleop run configs/exp_stc.yaml
extends: exp_mva.yaml
name: exp_stc
paper_scenario: exp_stc
buses:
  can0: {channel: exp_stc}
controller:
  force_scale: 1.0          # k_f, scenario 2

# The paper's user study (Sec. 5.2, Tables 6 and 7): draw a ~3 cm line along y on the tissue that
# moves along x, with motion compensation (this config) and without (the same with
# controller.scheme: direct_force_reflection). The experiments' setup (configs/exp_mva.yaml) in 2-DOF:
# master and slave move in x and y; x is switched, y follows. One virtual participant per seed.
#   teleop study configs/study_line.yaml --trials 10 --out runs/study_line
#   teleop run configs/study_line.yaml --seed 3                       # one compensated trial
extends: exp_mva.yaml
name: study_line
paper_scenario: null
duration_s: 60.0

world:
  operator:
    force:
      profile: regulated
      segments:
        - {force_n: 2.0, duration_s: 120.0}   # she presses with ~2 N until the line is drawn, then leaves
    draw:
      axis: y
      length_m: 0.03          # the line on the tissue (paper: ~3 cm)
      hand_speed_m_s: 0.0025  # 1.6 mm/s on the tissue at k_f 0.63: the paper's 3 cm in ~19 s
      felt_contact_fraction: 0.5
      start_after_s: 1.0      # she starts once she has felt steady contact for 1 s
      resume_after_s: 0.3
      perception_time_constant_s: 0.3
      ink_force_n: 0.05
    variability:              # per participant (seed): +-20% force, speed and correction gain, delay 0.12-0.25 s
      force_fraction: 0.2
      speed_fraction: 0.2
      gain_fraction: 0.2
      reaction_delay_s: [0.12, 0.25]

buses:                      # two axes per robot: one FD bus would run at 73%, so master and slave
  can0: {channel: study_line_master}   # sides get a bus each, as configs/hardware_socketcan.example.yaml
  can1:
    interface: virtual
    channel: study_line_slave
    bitrate: 1000000
    fd: true
    data_bitrate: 5000000
    receive_timeout_s: 0.0

devices:
  master_robot:
    axes: [x, y]
    simulated: {axes: [x, y]}
  slave_robot:
    bus: can1
    axes: [x, y]
    simulated: {axes: [x, y]}
  slave_sensor: {bus: can1}
  heart_tracker: {bus: can1}

controller:
  follow_axes: [y]          # the drawing direction: the slave follows the master

study:                      # teleop study: what a trial is, and how it is scored (teleop/study.py)
  trials: 10
  conditions:
    compensated: {controller.scheme: switched_impedance}
    baseline: {controller.scheme: direct_force_reflection}
  min_break_s: 0.05         # a contact loss (true tissue force below draw.ink_force_n) this long is a break point

# The paper's scenario 1 (configs/sim_mva.yaml) with every device behind a CAN bus: a python-can
# virtual bus, on which simulated firmware nodes run the simulated devices of each `simulated:`
# section. The paper's 10 kHz does not fit on a CAN bus (`teleop bus-load`): this runs at 1 kHz on
# one CAN FD bus, with PID gains that are stable at 1 kHz (the paper's are not below 7945 Hz).
#   teleop run configs/vcan_mva.yaml                  # over the virtual bus
#   teleop run configs/vcan_mva.yaml --backend sim    # the same devices in-process, no bus
name: vcan_mva
paper_scenario: sim_mva
duration_s: 40.0
seed: 1
clock: lockstep

world:
  backend: sim.world
  physics_rate_hz: 10000
  heart:                    # eq. (9), offset so the trial approaches, touches and leaves the heart
    axis: x
    offset_m: 0.010
    amplitude_m: 0.005
    frequency_rad_s: 7.5
  tissue:                   # eq. (7), Table 3; penalty contact (see sim_backends/tissue.py)
    touched_by: slave_robot
    stiffness_n_per_m: 200
    damping_ns_per_m: 4.5
    mass_kg: 0.25
    contact_stiffness_n_per_m: 2000
    contact_damping_ns_per_m: 4.0
  operator:                 # eq. (6) with f_h* = 5 - 5 cos(0.05 pi t), eq. (8); Table 3
    holds: master_robot
    axis: x
    mass_kg: 3.25
    damping_ns_per_m: 20
    stiffness_n_per_m: 300
    force: {profile: cosine, mean_n: 5.0, amplitude_n: 5.0, frequency_rad_s: 0.15707963267948966}
  noise:
    variance_n2: 0.005      # "additive zero-mean Gaussian noise with variance of 0.005"

buses:
  can0:                     # python-can's own keys, as can.Bus takes them
    interface: virtual
    channel: vcan_mva
    bitrate: 1000000
    fd: true
    data_bitrate: 5000000
    receive_timeout_s: 0.0  # lockstep: the nodes have answered before the reads
    # record: can0.blf      # raw traffic through python-can's writers (.blf, .asc, .log), under --out

devices:
  master_robot:
    backend: can.robot
    bus: can0
    node_id: 1
    profile: phantom
    axes: [x]
    simulated:
      backend: sim.phantom
      axes: [x]
  slave_robot:
    backend: can.robot
    bus: can0
    node_id: 2
    profile: phantom
    axes: [x]
    simulated:
      backend: sim.phantom
      axes: [x]
  master_sensor:
    backend: can.force_sensor
    bus: can0
    node_id: 3
    model: jr3
    simulated:
      backend: sim.jr3
      mounted_on: master_robot
      sample_rate_hz: 10000   # as in sim_mva; its node sends the latest sample at each SYNC
      tool_mass_kg: 0.0
      filter_cutoff_hz: 500   # JR3 on-board filter 1
  slave_sensor:
    backend: can.force_sensor
    bus: can0
    node_id: 4
    model: ati_gamma
    simulated:
      backend: sim.ati_gamma
      mounted_on: slave_robot
      sample_rate_hz: 10000
      tool_mass_kg: 0.0
      filter_cutoff_hz: 500
  heart_tracker:
    backend: can.heart_tracker
    bus: can0
    node_id: 5
    axes: [x]
    simulated:
      backend: sim.heart_tracker

controller:
  rate_hz: 1000
  force_scale: 0.63         # k_f, scenario 1
  axis: x
  roles:
    master_robot: master_robot
    master_sensor: master_sensor
    slave_robot: slave_robot
    slave_sensor: slave_sensor
    heart_tracker: heart_tracker
  master:                   # Table 3: Z_m1 (10 kg, 14 Ns/m, 10 N/m), Z_m2 (200 kg, 280 Ns/m, 200 N/m)
    no_contact: {stiffness_n_per_m: 10, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    contact: {stiffness_n_per_m: 200, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    pid: {kp: 0.37, ki: 9.0, kd: 0.0046, output_limit: 1.0e-3}
  slave:                    # Table 3: Z_s1 (10 kg, 14 Ns/m, 10 N/m), Z_s2 (0.004 kg, 0.28 Ns/m, 10 N/m)
    no_contact: {stiffness_n_per_m: 10, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    contact: {stiffness_n_per_m: 10, natural_frequency_rad_s: 5.774, damping_ratio: 0.577}  # 0.30 kg, 2.0 Ns/m: see README
    pid: {kp: 0.37, ki: 9.0, kd: 0.0046, output_limit: 1.0e-3}
  contact_detection:        # by position, as the paper's simulation; hysteresis 1 mm; leave after 20 ms clear
    method: position
    enter_threshold: 0.0
    exit_threshold: -0.001
    enter_debounce_s: 0.0
    exit_debounce_s: 0.02

telemetry:
  decimation: 1

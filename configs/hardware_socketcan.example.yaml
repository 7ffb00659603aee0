# A real two-robot setup on two SocketCAN buses, as the paper's experiments (Sec. 5) had it: the
# master PHANToM Premium 1.5A with its JR3 sensor on can0, the slave Quanser 2-DOF planar robot with
# its ATI Gamma sensor and the heart simulator's cam encoder on can1. One bus per side halves each
# bus's load (`teleop bus-load configs/hardware_socketcan.example.yaml`).
#
# It validates here (`teleop validate`); it runs only with the hardware, each device behind a node
# that speaks drivers/can/teleop.dbc. Before a run:
#   sudo ip link set can0 up type can bitrate 1000000 dbitrate 5000000 fd on
#   sudo ip link set can1 up type can bitrate 1000000 dbitrate 5000000 fd on
#   teleop run configs/hardware_socketcan.example.yaml --out runs/hw1
# Check it against pure simulation first (every device on its `simulated:` section, no bus):
#   teleop run configs/hardware_socketcan.example.yaml --backend sim --set clock=lockstep
#
# For a single-bus or different adapter, change the buses: block only; python-can takes these keys
# as they are (interface: pcan / kvaser / vector / ..., channel: that adapter's name).
name: hardware_socketcan
duration_s: 60.0
seed: 1
clock: wall                 # real hardware: cycles paced by the wall clock

# Used only by --backend sim (the world is built when some device is simulated in this process).
world:
  backend: sim.world
  physics_rate_hz: 10000
  heart:                    # the cam heart simulator: 9 mm peak to peak at 64 bpm
    axis: x
    offset_m: 0.010
    amplitude_m: 0.0045
    frequency_rad_s: 6.702
  tissue:
    touched_by: slave_robot
    stiffness_n_per_m: 200
    damping_ns_per_m: 4.5
    mass_kg: 0.25
    contact_stiffness_n_per_m: 2000
    contact_damping_ns_per_m: 4.0
  operator:
    holds: master_robot
    axis: x
    mass_kg: 3.25
    damping_ns_per_m: 20
    stiffness_n_per_m: 300
    force: {profile: cosine, mean_n: 2.0, amplitude_n: 2.0, frequency_rad_s: 0.15707963267948966}
  noise:
    variance_n2: 0.005

buses:
  can0:                     # master side
    interface: socketcan
    channel: can0
    bitrate: 1000000
    fd: true
    data_bitrate: 5000000
    receive_timeout_s: 0.0003   # wait up to 0.3 ms after the SYNC for the nodes' answers
    record: can0.blf            # raw traffic, under the run's --out directory
  can1:                     # slave side
    interface: socketcan
    channel: can1
    bitrate: 1000000
    fd: true
    data_bitrate: 5000000
    receive_timeout_s: 0.0003
    record: can1.blf

devices:
  master_robot:
    backend: can.robot
    bus: can0
    node_id: 1
    profile: phantom
    axes: [x, y]
    staleness_limit_s: 0.003    # three cycles
    simulated:
      backend: sim.phantom
      axes: [x, y]
  master_sensor:
    backend: can.force_sensor
    bus: can0
    node_id: 3
    model: jr3
    staleness_limit_s: 0.003
    simulated:
      backend: sim.jr3
      mounted_on: master_robot
      sample_rate_hz: 10000
      tool_mass_kg: 0.0
      filter_cutoff_hz: 500
  slave_robot:
    backend: can.robot
    bus: can1
    node_id: 2
    profile: quanser
    axes: [x, y]
    staleness_limit_s: 0.003
    simulated:
      backend: sim.quanser
      axes: [x, y]
  slave_sensor:
    backend: can.force_sensor
    bus: can1
    node_id: 4
    model: ati_gamma
    staleness_limit_s: 0.003
    simulated:
      backend: sim.ati_gamma
      mounted_on: slave_robot
      sample_rate_hz: 10000
      tool_mass_kg: 0.0
      filter_cutoff_hz: 500
  heart_tracker:
    backend: can.heart_tracker
    bus: can1
    node_id: 5
    axes: [x]
    staleness_limit_s: 0.003
    simulated:
      backend: sim.heart_tracker

controller:
  rate_hz: 1000
  force_scale: 0.63
  axis: x                   # the heart moves along x: switched impedance
  follow_axes: [y]          # the drawing direction: the slave follows the master
  roles:
    master_robot: master_robot
    master_sensor: master_sensor
    slave_robot: slave_robot
    slave_sensor: slave_sensor
    heart_tracker: heart_tracker
  master:                   # the experiments' contact impedance k_m2 300 N/m, m_m2 300 kg, c_m2 420 Ns/m
    no_contact: {stiffness_n_per_m: 10, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    contact: {stiffness_n_per_m: 300, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    pid: {kp: 0.37, ki: 9.0, kd: 0.0046, output_limit: 1.0e-3}   # stable at 1 kHz on eq. (5) (as configs/vcan_mva.yaml)
  slave:                    # k_s2 50 N/m, m_s2 0.02 kg, c_s2 1.4 Ns/m; the experiments' slave PID (N)
    no_contact: {stiffness_n_per_m: 10, natural_frequency_rad_s: 1.0, damping_ratio: 0.7}
    contact: {stiffness_n_per_m: 50, natural_frequency_rad_s: 50.0, damping_ratio: 0.7}
    pid: {kp: 1000, ki: 0, kd: 20, output_limit: 20}
  contact_detection:        # the experiments' 0.3 N force threshold on the slave's sensor
    method: force
    enter_threshold: 0.3
    exit_threshold: 0.2
    enter_debounce_s: 0.005
    exit_debounce_s: 0.02

telemetry:
  decimation: 1

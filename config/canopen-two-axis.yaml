# The two-axis crane of config/two-axis.yaml (the paper's crane on a 20 kg bridge girder, Remark 3) over
# CANopen: per axis a CiA 402 drive in cyclic synchronous torque and a CiA 406 encoder (the trolley's drive
# node 1 and encoder node 2, the bridge's drive node 4 and encoder node 5) and one CiA 410 swing sensor
# (node 3) whose slope long16 0x6010 is θ (along the trolley's x) and slope lateral16 0x6020 θy (along the
# bridge's y), on can0, the gateway their NMT master (node 127). The crane's keys are config/two-axis.yaml's
# (tests/test_canopen_two_axis.py holds them equal); the canopen section is config/canopen.yaml's with the
# bridge's nodes. The EDS paths are relative to this file: the simulated nodes' files next to it
# (config/canopen/); point them at your devices' own EDS files. Keys, units and bounds: README.md,
# "Configuration reference"; the objects, PDO maps, boot and node IDs: docs/CANOPEN.md.
protocol: canopen
bus:
  interface: socketcan
  channel: can0
  bitrate: 500000
crane:
  trolley_mass_kg: 7.0
  payload_mass_kg: 1.025
  rope_length_m: 0.75
  gravity_m_s2: 9.8
  friction_coulomb_n: 4.4
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.5
axes:
  trolley: {}                  # the one-axis keys above
  bridge:
    carriage_mass_kg: 20.0     # the bridge girder
    friction_coulomb_n: 8.0
    friction_xi_m_s: 0.01
    friction_kr_n_s2_m2: 1.0
    kp_n_m: 873.0
    kd_n_s_m: 105.0
    force_limit_n: 200.0
planner:
  kind: sun-fang
  swing_gain: 8.0              # λx = λy; the 3-D analogue of (14): λx > 1/cos²(10°) = 1.031, λy > 1.0154
  swing_limit_deg: 10.0
  reference:
    k1_per_s: 1.2
    k2_per_m: 0.48
    epsilon: 3.5
controller:                    # the trolley's PD; friction feed-forward and velocity estimate: the defaults
  kp_n_m: 250.0                #   (on the planned velocity, by the observer: no force chatter at standstill)
  kd_n_s_m: 30.0
daemon:
  period_s: 0.005
  tick_source: sync          # SYNC by the kernel's broadcast manager every period; the tick follows it
canopen:
  master_node_id: 127
  heartbeat_ms: 50           # every node's 0x1017; a heartbeat missing for 75 ms faults
  pdo_setup: configure       # or check: the maps were set with the drives' own tools
  sdo_timeout_s: 0.1
  boot_timeout_s: 10.0
  boot_retries: 2
  state_timeout_s: 0.5
  tpdo_missing_fault_after: 1
  trolley_drive:
    node_id: 1
    eds: canopen/cranegw-drive-402.eds
    motor: linear            # 0x6076 is the rated force in mN; rotary: radius_m, gear_ratio, efficiency
    increments_per_m: 100000
    quick_stop_option: 2     # 0x605A: ramp, then Switch on disabled
    abort_connection_option: 3   # 0x6007: quick stop when the gateway's heartbeat is lost
  trolley_encoder:
    node_id: 2
    eds: canopen/cranegw-encoder-406.eds
    increments_per_m: 100000
  bridge_drive:              # moves bridge, trolley and payload; its 0x6072 from axes.bridge.force_limit_n
    node_id: 4
    eds: canopen/cranegw-drive-402.eds
    motor: linear
    increments_per_m: 100000
    quick_stop_option: 2
    abort_connection_option: 3
  bridge_encoder:
    node_id: 5
    eds: canopen/cranegw-encoder-406.eds
    increments_per_m: 100000
  swing_sensor:
    node_id: 3
    eds: canopen/cranegw-inclinometer-410.eds
    resolution_mdeg: 10      # 0x6000: the slopes 0x6010 (θ) and 0x6020 (θy) count 0.01°
